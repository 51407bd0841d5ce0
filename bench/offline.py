"""Offline replay speed: samples per second of the vectorised path against the per-sample path
(the live service's WheelOdometry), on MRCLAM and on a generated 10-million-sample log.

    python -m bench.offline [--samples 10000000] [--per-sample-limit 200000]
"""

from __future__ import annotations

import argparse
import os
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


def end_to_end(log: WheelLog) -> dict:
    """`odos replay` of a .npz log into a .npz, timed by stage, and the plain-numpy baseline."""
    cfg = LocalisationParameters(speed_applies_to="next_interval", max_gap=2.0)
    with tempfile.TemporaryDirectory() as d:
        src, out = Path(d) / "wheels.npz", Path(d) / "est.npz"
        np.savez(src, t=log.t, wr=log.right, wl=log.left)
        t0 = time.perf_counter()
        back = read_wheel_log(src)
        t1 = time.perf_counter()
        traj = replay(back, cfg, engine="batch")
        t2 = time.perf_counter()
        write_npz(out, traj)
        t3 = time.perf_counter()
    b0 = time.perf_counter()
    plain_numpy(log)
    b1 = time.perf_counter()
    n = len(log.t)
    return {
        "samples": n,
        "read_s": t1 - t0,
        "replay_s": t2 - t1,
        "write_s": t3 - t2,
        "replay_samples_per_s": n / (t2 - t1),
        "end_to_end_samples_per_s": n / (t3 - t0),
        "baseline_samples_per_s": n / (b1 - b0),
        "load": os.getloadavg()[0],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=10_000_000)
    ap.add_argument(
        "--per-sample-limit",
        type=int,
        default=200_000,
        help="the per-sample path runs on this many samples (its rate is per sample)",
    )
    args = ap.parse_args(argv)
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
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "wheels.csv"
        n = min(1_000_000, args.samples)
        np.savetxt(
            path,
            np.column_stack([big.t[:n], big.right[:n], big.left[:n]]),
            fmt="%.6f",
            delimiter=",",
            header="t,wr,wl",
            comments="",
        )
        start = time.perf_counter()
        read_wheel_log(path)
        read_rate = n / (time.perf_counter() - start)
    io = end_to_end(big)
    print(
        f"10 M samples end to end: read .npz {io['read_s']:.2f} s, replay with covariance "
        f"{io['replay_s']:.2f} s ({io['replay_samples_per_s'] / 1e6:.2f} M samples/s), write .npz "
        f"{io['write_s']:.2f} s; plain numpy pose integration of the same arcs (no covariance, "
        f"no checks: the baseline) {io['baseline_samples_per_s'] / 1e6:.2f} M samples/s, ratio "
        f"{io['replay_samples_per_s'] / io['baseline_samples_per_s']:.2f}"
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
    print(f"reading CSV: {read_rate:,.0f} lines/s")
    result = {"rows": rows, "csv_read_lines_per_s": read_rate, "end_to_end": io}
    print(f"written to {save('offline', result)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
