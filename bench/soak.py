"""Soak (issue 12): 10 robots at 100 Hz each for 10 minutes through one localisation process
per robot; loss, latency and the growth of resident memory from the end of the warm-up (60 s)
to the end (goal: < 5 %, no loss).

    python -m bench.soak [--seconds 600] [--robots 10]
"""

from __future__ import annotations

import argparse

from .common import save, table
from .scale import run_robots

WARM_UP_S = 60.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--robots", type=int, default=10)
    args = ap.parse_args(argv)
    r = run_robots(args.robots, args.seconds)
    series = r["rss_series"]
    warm = [rss for t, rss in series if t >= min(WARM_UP_S, args.seconds / 2)]
    growth = (series[-1][1] / warm[0] - 1) * 100 if warm else float("nan")
    row = {
        "robots": r["robots"],
        "seconds": args.seconds,
        "messages": r["messages"],
        "loss": r["loss"],
        "p50_us": r["p50_us"],
        "p99_us": r["p99_us"],
        "rss_after_warm_up_mb": warm[0] if warm else float("nan"),
        "rss_end_mb": series[-1][1],
        "rss_growth_pct": growth,
    }
    print(table([row], list(row)))
    print(f"written to {save('soak', {'row': row, 'rss_series': series})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
