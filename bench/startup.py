"""`odos up`'s services forked from one fork server (the default) against a Python start each
(`--cold-starts`), alternated in one run: the CPU seconds of the whole stack over a short run,
the time to the first pose, the stack's memory (PSS: shared pages counted once) and how soon a
killed localisation's odom flows again. Ratios: forked / cold.

    python -m bench.startup [--repeat 3] [--seconds 3]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time

import psutil

from .common import ROOT, free_port, save, table
from .faults import kill_and_time

MODES = {"forked": (), "cold": ("--cold-starts",)}


def _stack_pss_kb(root: psutil.Process) -> int:
    """PSS of a process and all its descendants (kB): each shared page counted once."""
    total = 0
    for proc in [root, *root.children(recursive=True)]:
        try:
            total += proc.memory_full_info().pss // 1024
        except psutil.Error:
            continue
    return total


def one_up(mode: str, seconds: float) -> dict:
    """`odos up --duration SECONDS`: CPU-s of it and every process it reaped (the services, the
    fork server), seconds to its first pose line, the stack's PSS at that line."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ODOS_")}
    env["ODOS_LOG_LEVEL"] = "WARNING"
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.monotonic()
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "odos.cli",
            "up",
            "-l",
            f"tcp/127.0.0.1:{free_port()}",
            "--log-dir",
            tempfile.mkdtemp(prefix="odos-startup-"),
            "--duration",
            f"{seconds:g}",
            *MODES[mode],
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    first = pss = None
    for line in up.stdout:
        if line.startswith("x ") and first is None:
            first = time.monotonic() - t0
            pss = _stack_pss_kb(psutil.Process(up.pid))
    up.wait(60)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    return {"mode": mode, "stack CPU s": cpu, "first pose s": first, "PSS MB": (pss or 0) / 1024}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=3.0, help="each odos up runs this long")
    args = ap.parse_args(argv)
    rows = []
    for _ in range(args.repeat):
        for mode in MODES:  # alternated: a loaded machine moves both alike
            row = one_up(mode, args.seconds)
            kill = kill_and_time("localisation", up_args=MODES[mode])
            row["odom back after kill -9 s"] = kill["output back s"]
            rows.append(row)
            print(table([row], list(row)), flush=True)
    columns = list(rows[0])
    print(table(rows, columns))
    ratios = {}
    for column in columns[1:]:
        forked = [r[column] for r in rows if r["mode"] == "forked"]
        cold = [r[column] for r in rows if r["mode"] == "cold"]
        ratios[column] = sum(forked) / sum(cold)
    print("forked / cold: " + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items()))
    print(f"written to {save('startup', {'runs': rows, 'forked_over_cold': ratios})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
