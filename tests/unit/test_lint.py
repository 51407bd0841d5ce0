"""The lint gate (issue 21), run by every `make test` and so by .ci/run: ruff's lint rules and
formatter (configuration in pyproject.toml) and vulture's dead-code check, each with zero
findings."""

import subprocess
import sys

from conftest import ROOT

#: What the dead-code check reads: all shipped code, and the allow-list of public API on purpose.
DEAD_CODE_SCOPE = ["odos", "schemas", "services", "bench", "tests/dead_code_allowlist.py"]


def run(*argv: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", *argv], cwd=ROOT, capture_output=True, text=True, timeout=120
    )


def test_ruff_finds_nothing():
    proc = run("ruff", "check", "--no-cache", "--output-format=concise", ".")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_the_tree_is_ruff_formatted():
    proc = run("ruff", "format", "--no-cache", "--check", ".")
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_no_dead_code():
    proc = run("vulture", *DEAD_CODE_SCOPE)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert proc.stdout == ""
