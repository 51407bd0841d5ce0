"""The layout's rules (issue 13), checked on every `make test`: the import-linter contracts of
pyproject.toml, __init__ files that only re-export, and services/ holding only processes."""

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT


def test_import_contracts_are_kept():
    lint = shutil.which("lint-imports", path=str(Path(sys.executable).parent))
    assert lint, "import-linter is a test dependency (pip install -e '.[test]')"
    proc = subprocess.run([lint], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "7 kept, 0 broken" in proc.stdout


def test_init_files_only_re_export():
    for init in [
        *ROOT.glob("odos/**/__init__.py"),
        *ROOT.glob("schemas/__init__.py"),
        *ROOT.glob("services/**/__init__.py"),
    ]:
        tree = ast.parse(init.read_text())
        code = [
            n
            for n in tree.body
            if isinstance(n, (ast.FunctionDef, ast.ClassDef, ast.AsyncFunctionDef))
        ]
        assert not code, f"{init.relative_to(ROOT)} defines {[n.name for n in code]}"


def test_services_hold_only_processes():
    from schemas import CONTAINER, ROUTER, SERVICES

    allowed = {"__init__.py", "__main__.py", "service.py", "core.py"}
    processes = {p.name for p in (ROOT / "services").iterdir() if (p / "__main__.py").exists()}
    declared = (ROUTER, *SERVICES, CONTAINER)
    assert processes == {s.name for s in declared}  # the one list names them all
    assert all(s.role for s in declared)
    for service in (ROOT / "services").iterdir():
        if service.is_dir() and service.name != "__pycache__":
            files = {f.name for f in service.glob("*.py")}
            assert {"__main__.py", "service.py"} <= files, service.name
            assert files <= allowed, (service.name, files - allowed)


def test_shell_completion_completes_commands(tmp_path):
    """`eval "$(register-python-argcomplete odos)"` in bash: what the shell would be offered."""
    odos = shutil.which("odos", path=str(Path(sys.executable).parent))
    assert odos, "the odos console script is installed with the package"
    out = tmp_path / "completions"
    env = {
        "_ARGCOMPLETE": "1",
        "_ARGCOMPLETE_STDOUT_FILENAME": str(out),
        "COMP_LINE": "odos topic ",
        "COMP_POINT": "11",
        "PATH": "/usr/bin:/bin",
    }
    subprocess.run([odos], env=env, timeout=60, capture_output=True)
    offered = set(out.read_text().replace("\x0b", " ").split())
    assert {"list", "echo", "pub", "info", "hz"} <= offered


def test_cli_errors_are_mapped_in_main_only():
    """No ``except X as exc: raise CliError(str(exc))`` in odos/cli: a library error carries
    the line the CLI prints, and odos/cli/main.py maps every OdosError to it."""
    wrappers = []
    for path in (ROOT / "odos" / "cli").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ExceptHandler) or node.name is None:
                continue
            for stmt in node.body:
                call = stmt.exc if isinstance(stmt, ast.Raise) else None
                if (
                    isinstance(call, ast.Call)
                    and getattr(call.func, "id", "") == "CliError"
                    and len(call.args) == 1
                    and isinstance(call.args[0], ast.Call)
                    and getattr(call.args[0].func, "id", "") == "str"
                ):
                    wrappers.append(f"{path.relative_to(ROOT)}:{stmt.lineno}")
    assert not wrappers


def test_every_error_a_user_can_cause_is_an_odos_error():
    from odos.bag import BagError
    from odos.calibration.wheels import CalibrationError
    from odos.cli.common import CliError
    from odos.config import ConfigError, OdosError
    from odos.odometry.offline import EngineError
    from odos.tf import TransformError, UrdfError
    from odos.trajectory import LogFormatError
    from odos.trajectory.metrics import EvaluationError

    for error in (BagError, CalibrationError, CliError, ConfigError, EngineError):
        assert issubclass(error, OdosError), error
    for error in (TransformError, UrdfError, LogFormatError, EvaluationError):
        assert issubclass(error, OdosError), error


def test_a_library_error_is_one_line_from_main(tmp_path, capsys):
    from odos.cli.main import main

    bad = tmp_path / "bad.tum"
    bad.write_text("0 1 2\n")
    assert main(["eval", str(bad), str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("odos eval: error: ") and "bad.tum" in err
    assert main(["replay", str(tmp_path / "missing.csv"), "--out", str(tmp_path / "o.tum")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "missing.csv" in err, err


def fresh_interpreter(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    """``python ARGS`` with only this checkout on its path and ``env`` as its only extra
    variables (nothing of the developer's environment)."""
    return subprocess.run(
        [sys.executable, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT), **(env or {})},
    )


def fresh_interpreter_prints(code: str, env: dict | None = None) -> str:
    """What ``code`` prints in a fresh interpreter (see fresh_interpreter)."""
    proc = fresh_interpreter("-c", code, env=env)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.strip()


def test_importing_the_odometry_loads_no_urdf_parser_zenoh_or_wire_messages():
    """A fresh interpreter: ``import odos.odometry`` (the integrator, replay, the gyro filter)
    brings numpy and the trajectory types, not urdfdom-py, zenoh, or schemas through odos.tf."""
    code = (
        "import sys, odos.odometry as o\n"
        "o.WheelOdometry, o.replay, o.GyroHeadingFilter, o.integrate_batch\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('urdf_parser_py', 'zenoh', 'schemas') or m.startswith('odos.tf')))"
    )
    assert fresh_interpreter_prints(code) == "[]"


def test_every_odos_call_in_the_tests_goes_through_the_clean_helper():
    """``[sys.executable, "-m", "odos.cli", ...]`` only in conftest.odos_cli / odos_popen, which
    drop every inherited ODOS_* variable (a developer's own settings never reach a test)."""
    raw = []
    for path in (ROOT / "tests").rglob("*.py"):
        if path.name == "conftest.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if (
                isinstance(node, ast.List)
                and node.elts
                and ast.unparse(node.elts[0]) == "sys.executable"
                and any(isinstance(e, ast.Constant) and e.value == "odos.cli" for e in node.elts)
            ):
                raw.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not raw


def test_one_recorder_listens_for_every_test():
    """conftest.Recorder is the tests' only class that declares a subscriber."""
    others = []
    for path in (ROOT / "tests").rglob("test_*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and "declare_subscriber" in ast.unparse(node):
                others.append(f"{path.relative_to(ROOT)}:{node.name}")
    assert not others


def test_the_router_and_a_light_command_start_without_numpy_rosbags_or_the_urdf_parser():
    """The package ``__init__`` files load their names on first use (odos._lazy) and ``odos
    COMMAND`` builds only that command's parser: the router and `odos nodes` / `odos probe`
    import none of the heavy libraries they do not use (each costs CPU at every start)."""
    code = (
        "import sys\n"
        "import services.router.service\n"
        "from odos.cli.main import build_parser\n"
        "build_parser('nodes').parse_args(['nodes'])\n"
        "build_parser('probe')\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & "
        "{'numpy', 'rosbags', 'urdf_parser_py', 'matplotlib'}))"
    )
    assert fresh_interpreter_prints(code) == "[]"


def test_every_command_word_is_mapped_to_the_module_that_declares_it():
    import argparse

    from odos.cli.main import COMMAND_MODULES, build_parser

    def words(parser) -> set[str]:
        (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        return set(sub.choices)

    assert words(build_parser()) - {"router"} == set(COMMAND_MODULES)
    for command in COMMAND_MODULES:  # each module alone declares its word
        assert command in words(build_parser(command))


def test_localisation_and_the_tf_messages_load_no_urdf_parser():
    """odos.tf's names load on first use: localisation (a quaternion from a yaw) and the TF
    buffer do not pay for urdfdom-py, lxml and yaml (~50 ms of CPU at each start)."""
    code = (
        "import sys\n"
        "import services.localisation.service\n"
        "from odos.tf import TfBuffer, quaternion_msg_from_yaw\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'urdf_parser_py', 'lxml', 'yaml'}))"
    )
    assert fresh_interpreter_prints(code) == "[]"


def test_a_service_runs_numpy_with_one_blas_thread_unless_the_user_says_otherwise():
    """OpenBLAS's pool (one thread per core, ~0.13 CPU-s at numpy's import) buys nothing for 3x3
    matrices: every odos process defaults to one thread, and a user's own choice stands."""
    code = (
        "import os, services.localisation.service, numpy\n"
        "print(os.environ.get('OPENBLAS_NUM_THREADS'))"
    )
    assert fresh_interpreter_prints(code) == "1"
    assert fresh_interpreter_prints(code, env={"OPENBLAS_NUM_THREADS": "3"}) == "3"


@pytest.mark.timeout(60)
def test_sessions_share_zenohs_receiving_thread_unless_the_user_sets_zenoh_runtime():
    """The one session helper hands Zenoh's rx, acc and net runtimes over to the application
    runtime (one thread hand-off less per message); a user's own ZENOH_RUNTIME stands."""
    code = (
        "import os\n"
        "from odos.config import ZenohParameters\n"
        "from odos.runtime import open_session\n"
        "s = open_session(ZenohParameters(), mode='peer', listen=['tcp/127.0.0.1:0'])\n"
        "print(os.environ.get('ZENOH_RUNTIME'))\n"
        "s.close()"
    )
    assert fresh_interpreter_prints(code) == (
        "(rx: (handover: app), acc: (handover: app), net: (handover: app))"
    )
    assert fresh_interpreter_prints(code, env={"ZENOH_RUNTIME": "()"}) == "()"


@pytest.mark.timeout(60)
@pytest.mark.parametrize("value", ["garbage", "(app: (nonsense: 1))", "(rx: (handover: bus))"])
def test_a_zenoh_runtime_zenoh_cannot_read_is_one_line_naming_it_not_a_panic(value):
    """Zenoh parses ZENOH_RUNTIME inside zenoh.open and panics on a bad one (a Rust backtrace);
    odos checks it first: a command and a service stop before any session, with one line."""
    from conftest import odos_cli

    nodes = odos_cli("nodes", "-e", "tcp/127.0.0.1:9", env={"ZENOH_RUNTIME": value}, timeout=30)
    router = fresh_interpreter(
        "-m", "services.router", "-l", "tcp/127.0.0.1:0", env={"ZENOH_RUNTIME": value}
    )
    for proc in (nodes, router):
        assert proc.returncode == 2, proc.stderr
        assert proc.stderr.count("\n") == 1 and f"ZENOH_RUNTIME={value!r}" in proc.stderr
        assert "panicked" not in proc.stderr and "Traceback" not in proc.stderr
