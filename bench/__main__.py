"""`make bench` / `python -m bench`: every benchmark, each printing its table and writing JSON
to bench/results/. A single one: python -m bench.latency (throughput, offline, scale)."""

from __future__ import annotations

import sys

from . import (
    faults,
    health,
    imu,
    latency,
    noise,
    offline,
    readers,
    ros2,
    scale,
    soak,
    throughput,
    web,
)


def main() -> int:
    failed = []
    for module in (
        latency,
        ros2,
        throughput,
        offline,
        readers,
        scale,
        faults,
        health,
        noise,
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
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
