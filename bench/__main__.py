"""`make bench` / `python -m bench`: every benchmark, each printing its table and writing JSON
to bench/results/. A single one: python -m bench.latency (throughput, offline, scale)."""

from __future__ import annotations

import sys

from . import (
    calibration,
    cost,
    faults,
    flood,
    health,
    imu,
    latency,
    noise,
    offline,
    readers,
    ros2,
    scale,
    soak,
    startup,
    summary,
    throughput,
    web,
)

FLEET_RUN = [
    "--robots",
    "200",
    "--robots-per-process",
    "0",
    "--repeat",
    "3",
    "--no-memory",
    "--name",
    "fleet",
]


def main() -> int:
    failed = []
    for module in (
        latency,
        ros2,
        cost,
        flood,
        throughput,
        offline,
        readers,
        scale,
        faults,
        startup,
        health,
        noise,
        calibration,
        imu,
        soak,
        web,
    ):
        print(f"\n== {module.__name__} ==", flush=True)
        try:
            module.main([])
        except Exception as exc:  # one failing benchmark must not hide the others' figures
            print(f"{module.__name__} failed: {exc}", file=sys.stderr)
            failed.append(module.__name__)
    print("\n== fleet: 200 robots x 100 Hz, 25 per process, three runs ==", flush=True)
    try:
        scale.main(FLEET_RUN)
    except Exception as exc:
        print(f"fleet failed: {exc}", file=sys.stderr)
        failed.append("fleet")
    print("\n== targets (every figure against a baseline of this run) ==", flush=True)
    summary.main([])
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
