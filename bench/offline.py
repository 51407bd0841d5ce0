"""Offline replay speed: samples per second of the vectorised path against the per-sample path
(the live service's WheelOdometry), on MRCLAM and on a generated 10-million-sample log.

    python -m bench.offline [--samples 10000000] [--per-sample-limit 200000] [--repeat 3]

    python -m bench.offline --against ../main-before --repeat 2   (before/after, CPU time)

Each stage is timed as wall time and as this process's CPU time (time.process_time), the best of
--repeat runs; the replay's baseline is plain numpy integrating the same arcs right after it.
"""

from __future__ import annotations

import argparse
import inspect
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from odos.odometry import LocalisationParameters, replay
from odos.trajectory import WheelLog, read_wheel_log, write_npz

from .common import ROOT, save, table

MRCLAM = ROOT.parent / "shared" / "datasets" / "mrclam7" / "Robot1_Odometry.dat"


def generated(n: int, seed: int = 7) -> WheelLog:
    """Wheel speeds at 100 Hz with jittered stamps, a few duplicates and a gap."""
    rng = np.random.default_rng(seed)
    t = 1000.0 + np.cumsum(rng.uniform(0.008, 0.012, n))
    wr = 5.0 + np.sin(t * 0.1) + rng.normal(0, 0.2, n)
    wl = 5.0 + np.cos(t * 0.13) + rng.normal(0, 0.2, n)
    return WheelLog("speeds", t, wr, wl)


def clocks(fn, *args):
    """(result, (wall, CPU) seconds) of one call: the CPU time of this process counts only its
    own work, so it moves less than the wall time when other programs share the cores."""
    w, c = time.perf_counter(), time.process_time()
    result = fn(*args)
    return result, (time.perf_counter() - w, time.process_time() - c)


def rate(log: WheelLog, engine: str, limit: int | None = None) -> tuple[float, int]:
    if limit and len(log.t) > limit:
        log = WheelLog(log.kind, log.t[:limit], log.right[:limit], log.left[:limit])
    cfg = LocalisationParameters(speed_applies_to="next_interval", max_gap=2.0)
    start = time.perf_counter()
    replay(log, cfg, engine=engine)
    return len(log.t) / (time.perf_counter() - start), len(log.t)


def plain_numpy(log: WheelLog) -> None:
    """The same arcs integrated in the fewest numpy passes (midpoint heading, no covariance, no
    stamp rules): what numpy itself costs on this machine now."""
    dt = np.diff(log.t)
    ds = (log.right[:-1] + log.left[:-1]) * (0.5 * 0.05 * dt)
    dth = (log.right[:-1] - log.left[:-1]) * (0.05 / 0.19 * dt)
    th = np.cumsum(dth)
    a = th - 0.5 * dth
    np.cumsum(ds * np.cos(a))
    np.cumsum(ds * np.sin(a))


def end_to_end(log: WheelLog, repeat: int = 3) -> dict:
    """`odos replay` of a .npz log into a .npz, timed by stage (wall and CPU, the best of
    ``repeat`` runs), each replay followed by the plain-numpy baseline on the same arcs."""
    cfg = LocalisationParameters(speed_applies_to="next_interval", max_gap=2.0)
    best: dict[str, tuple[float, float]] = {}

    def keep(stage: str, times: tuple[float, float]) -> None:
        old = best.get(stage, (math.inf, math.inf))
        best[stage] = (min(old[0], times[0]), min(old[1], times[1]))

    with tempfile.TemporaryDirectory() as d:
        src, out = Path(d) / "wheels.npz", Path(d) / "est.npz"
        write_wheel_npz(src, log)
        for _ in range(repeat):
            back, times = clocks(read_wheel_log, src)
            keep("read", times)
            traj, times = clocks(replay, back, cfg, None, "batch")
            keep("replay", times)
            keep("write", clocks(write_npz, out, traj)[1])
            del traj, back  # the next run allocates its own, as a fresh `odos replay` would
            keep("baseline", clocks(plain_numpy, log)[1])
    n = len(log.t)
    row = {"samples": n, "repeat": repeat, "load": os.getloadavg()[0]}
    for stage, (wall, cpu) in best.items():
        row[f"{stage}_s"] = wall
        row[f"{stage}_cpu_s"] = cpu
    row["replay_samples_per_s"] = n / best["replay"][0]
    row["replay_cpu_samples_per_s"] = n / best["replay"][1]
    row["end_to_end_samples_per_s"] = n / sum(best[s][0] for s in ("read", "replay", "write"))
    row["baseline_samples_per_s"] = n / best["baseline"][0]
    row["baseline_cpu_samples_per_s"] = n / best["baseline"][1]
    return row


_COST = """
import json, sys, time
import numpy as np
from odos.odometry import LocalisationParameters, replay
from odos.trajectory import WheelLog
{generated}
{plain_numpy}
n, repeat = int(sys.argv[1]), int(sys.argv[2])
log = generated(n)
cfg = LocalisationParameters(speed_applies_to="next_interval", max_gap=2.0)
best = [float("inf")] * 2
for _ in range(repeat):
    c = time.process_time()
    traj = replay(log, cfg, engine="batch")
    best[0] = min(best[0], time.process_time() - c)
    del traj
    c = time.process_time()
    plain_numpy(log)
    best[1] = min(best[1], time.process_time() - c)
odos = __import__("odos").__file__
print(json.dumps({{"replay_cpu_s": best[0], "baseline_cpu_s": best[1], "odos": odos}}))
"""


def replay_cost(checkout: Path, n: int, repeat: int) -> dict:
    """The replay's CPU time with odos imported from ``checkout`` (a worktree of another
    commit), and plain numpy's in the same process: the before/after figure."""
    code = _COST.format(
        generated=inspect.getsource(generated), plain_numpy=inspect.getsource(plain_numpy)
    )
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    out = subprocess.run(  # in the checkout: python -c puts the working directory first
        [sys.executable, "-c", code, str(n), str(repeat)],
        cwd=checkout,
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=1800,
    )
    row = json.loads(out.stdout.splitlines()[-1])
    row["ns_per_sample"] = row["replay_cpu_s"] / n * 1e9
    row["ratio"] = row["baseline_cpu_s"] / row["replay_cpu_s"]
    return row


def csv_read(log: WheelLog, lines: int, repeat: int = 3) -> dict:
    """Reading a CSV wheel log (checked row by row) against reading the same log as .npz."""
    with tempfile.TemporaryDirectory() as d:
        path, npz = Path(d) / "wheels.csv", Path(d) / "wheels.npz"
        part = WheelLog(log.kind, log.t[:lines], log.right[:lines], log.left[:lines])
        np.savetxt(
            path,
            np.column_stack([part.t, part.right, part.left]),
            fmt="%.6f",
            delimiter=",",
            header="t,wr,wl",
            comments="",
        )
        write_wheel_npz(npz, part)
        csv = min(clocks(read_wheel_log, path)[1] for _ in range(repeat))
        binary = min(clocks(read_wheel_log, npz)[1] for _ in range(repeat))
    return {
        "lines": lines,
        "csv_s": csv[0],
        "csv_cpu_s": csv[1],
        "npz_s": binary[0],
        "npz_cpu_s": binary[1],
        "csv_lines_per_s": lines / csv[0],
    }


def write_wheel_npz(path: Path, log: WheelLog) -> None:
    np.savez(path, t=log.t, wr=log.right, wl=log.left)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10_000_000)
    ap.add_argument(
        "--per-sample-limit",
        type=int,
        default=200_000,
        help="the per-sample path runs on this many samples (its rate is per sample)",
    )
    ap.add_argument("--repeat", type=int, default=3, help="timed runs of each stage (the best)")
    ap.add_argument(
        "--against",
        metavar="CHECKOUT",
        type=Path,
        help="only the replay's CPU time, alternately with odos from CHECKOUT (a worktree of "
        "the commit before a change) and from this one, two rounds",
    )
    args = ap.parse_args(argv)
    if args.against:
        rows = []
        for _ in range(2):
            for name, checkout in (("before", args.against), ("this", ROOT)):
                row = replay_cost(checkout, args.samples, args.repeat)
                rows.append({"code": name, **row, "load": os.getloadavg()[0]})
        print(table(rows, ["code", "ns_per_sample", "replay_cpu_s", "ratio", "load", "odos"]))
        print("ratio: plain numpy's CPU time over the replay's, same process")
        save("offline_against", {"rows": rows, "against": str(args.against)})
        return 0
    rows = []
    logs = []
    if MRCLAM.exists():
        logs.append(("MRCLAM Robot1", read_wheel_log(MRCLAM)))
    big = generated(args.samples)
    logs.append((f"generated {args.samples:,}", big))
    for name, log in logs:
        batch, _ = rate(log, "batch")
        per, n_per = rate(log, "per-sample", args.per_sample_limit)
        rows.append(
            {
                "log": name,
                "samples": len(log.t),
                "batch samples/s": batch,
                "per-sample samples/s": per,
                "per-sample measured on": n_per,
                "speed-up": batch / per,
            }
        )
    # reading a text log is part of `odos replay`; measured on a 1-million-line CSV
    reading = csv_read(big, min(1_000_000, args.samples), args.repeat)
    io = end_to_end(big, args.repeat)
    n = io["samples"]
    print(
        f"{n / 1e6:.0f} M samples, best of {io['repeat']}, load average {io['load']:.1f}; "
        "wall (CPU) seconds:\n"
        f"  read .npz {io['read_s']:.2f} ({io['read_cpu_s']:.2f}), replay with covariance "
        f"{io['replay_s']:.2f} ({io['replay_cpu_s']:.2f}), write .npz {io['write_s']:.2f} "
        f"({io['write_cpu_s']:.2f})\n"
        f"  replay {io['replay_samples_per_s'] / 1e6:.2f} M samples/s wall, "
        f"{io['replay_cpu_samples_per_s'] / 1e6:.2f} M/s CPU; plain numpy pose integration of "
        f"the same arcs (no covariance, no checks: the baseline) "
        f"{io['baseline_samples_per_s'] / 1e6:.2f} M/s wall, "
        f"{io['baseline_cpu_samples_per_s'] / 1e6:.2f} M/s CPU; ratio "
        f"{io['replay_samples_per_s'] / io['baseline_samples_per_s']:.2f} wall, "
        f"{io['replay_cpu_samples_per_s'] / io['baseline_cpu_samples_per_s']:.2f} CPU\n"
        f"  per sample: read .npz {io['read_cpu_s'] / n * 1e9:.0f} ns, replay "
        f"{io['replay_cpu_s'] / n * 1e9:.0f} ns, write .npz {io['write_cpu_s'] / n * 1e9:.0f} ns "
        f"(CPU)"
    )
    print(
        table(
            rows,
            [
                "log",
                "samples",
                "batch samples/s",
                "per-sample samples/s",
                "per-sample measured on",
                "speed-up",
            ],
        )
    )
    print(
        f"reading {reading['lines']:,} lines: CSV {reading['csv_s']:.2f} s "
        f"({reading['csv_lines_per_s']:,.0f} lines/s, "
        f"{reading['csv_cpu_s'] / reading['lines'] * 1e9:.0f} ns a line CPU), the same as .npz "
        f"{reading['npz_s']:.3f} s"
    )
    result = {
        "rows": rows,
        "csv_read_lines_per_s": reading["csv_lines_per_s"],
        "reading": reading,
        "end_to_end": io,
    }
    print(f"written to {save('offline', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
