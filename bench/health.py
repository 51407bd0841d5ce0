"""What a healthcheck costs (issue 14): the compose check of the health file (a shell and
`stat`) against `odos probe` (a new Python with a Zenoh session), each run 10 times against a
running service; CPU seconds per check, and their ratio.

    python -m bench.health
"""

from __future__ import annotations

import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from odos.runtime import health_path

from .common import ROOT, Cluster, save, session, table

RUNS = 10


def _cost(cmd: list[str]) -> dict:
    """CPU s of one run of ``cmd`` (children's rusage, measured around the runs)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    ok = 0
    for _ in range(RUNS):
        ok += subprocess.run(cmd, cwd=ROOT, capture_output=True, timeout=60).returncode == 0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime) / RUNS
    return {"cpu_s": cpu, "passed": ok}


def main(argv=None) -> int:
    given = Path(tempfile.mkdtemp()) / "odos.health"
    health = Path(health_path(str(given), "puzzlebot", "localisation"))  # its own file
    with Cluster() as c:
        c.service("localisation", "-p", f"health_file={given}")
        with session(c.endpoint) as s:
            c.wait_alive(s, "puzzlebot", ["localisation"])
        while not health.exists():
            time.sleep(0.05)
        shell = _cost(["sh", "-c", f"test $(( $(date +%s) - $(stat -c %Y {health}) )) -lt 5"])
        probe = _cost([sys.executable, "-m", "odos.cli", "probe", "localisation", "-e", c.endpoint])
    rows = [
        {"check": "health file (sh + stat)", **shell},
        {"check": "odos probe (Python + Zenoh)", **probe},
    ]
    for r in rows:
        r["cpu / shell"] = r["cpu_s"] / shell["cpu_s"] if shell["cpu_s"] else float("nan")
    print(table(rows, ["check", "cpu_s", "passed", "cpu / shell"]))
    print(
        f"at one check every 5 s: {shell['cpu_s'] / 5 * 100:.3f} % of a core (health file), "
        f"{probe['cpu_s'] / 5 * 100:.1f} % (odos probe), per service"
    )
    print(f"written to {save('health', {'rows': rows})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
