"""Scale and memory: 1, 10, 50 and 100 robots at 100 Hz through one router on this machine.

Each robot has its own localisation process (--ns robotN), or, with --robots-per-process K,
K robots share one (localisation.namespaces); the benchmark publishes every
robot's wheel samples at 100 Hz and receives every robot's odom. Per N: CPU of each service
(mean over the localisation processes) and of the router, p99 latency wheels -> odom, loss.
Memory: resident set of each service at rest (one robot, simulator running) and of
localisation and the router under the 100-robot load.

    python -m bench.scale [--robots 1,10,50,100] [--seconds 5]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import psutil

from odos.odometry.parameters import robots_per_process_for
from schemas import SERVICE_NAMES as SERVICES

from .common import Cluster, percentiles, save, session, table
from .drive import ROBOTS_PER_DRIVER, Drivers


def rss_mb(pid: int) -> float:
    return psutil.Process(pid).memory_info().rss / 2**20


def memory_at_rest(settle_s: float = 3.0) -> dict:
    with Cluster() as c:
        procs = {name: c.service(name) for name in SERVICES}
        s = session(c.endpoint)
        try:
            for name in SERVICES:
                c.wait_alive(s, "puzzlebot", [name])
            time.sleep(settle_s)
            out = {name: rss_mb(p.pid) for name, p in procs.items()}
            out["router"] = rss_mb(c.procs[0][1].pid)
        finally:
            s.close()
    return out


def run_robots(
    n: int,
    seconds: float,
    rate_hz: float = 100.0,
    per_process: int = 1,
    per_driver: int = ROBOTS_PER_DRIVER,
    batch_period: float | None = None,
) -> dict:
    """``batch_period``: localisation.fleet_batch_period of the fleet processes (None: the
    default)."""
    extra = (
        [] if batch_period is None else ["-p", f"localisation.fleet_batch_period={batch_period}"]
    )
    warm = int(rate_hz * 0.5)  # the first 0.5 s include route set-up
    ticks = warm + int(seconds * rate_hz)
    with Cluster() as c:
        if per_process == 1:
            locs = [c.service("localisation", "--ns", f"robot{i}") for i in range(n)]
        else:  # a fleet: each localisation process serves per_process robots
            locs = [
                c.service(
                    "localisation",
                    "-p",
                    "localisation.namespaces="
                    + ",".join(f"robot{i}" for i in range(a, min(a + per_process, n))),
                    *extra,
                )
                for a in range(0, n, per_process)
            ]
        rx = session(c.endpoint)
        try:
            c.wait_alive(rx, "*", ["localisation"], timeout=120, count=n)
        finally:
            rx.close()
        procs = [psutil.Process(p.pid) for p in locs]
        router = psutil.Process(c.procs[0][1].pid)
        drivers = Drivers(c, c.endpoint, n, ticks, rate_hz, per_driver=per_driver)
        drivers.sleep_until(drivers.at(warm))
        cpu0 = [p.cpu_times() for p in procs]
        r0 = router.cpu_times()
        d0 = drivers.cpu_s()
        open_ns = time.perf_counter_ns()
        rss_series: list[tuple[float, float]] = []  # (s since start, largest RSS MB)
        for t in range(0, int(seconds), 10):  # every 10 s: for the soak's growth figure
            drivers.sleep_until(drivers.at(warm) + int(t * 1e9))
            rss_series.append((float(t), max(p.memory_info().rss for p in procs) / 2**20))
        drivers.sleep_until(drivers.at(ticks))
        close_ns = time.perf_counter_ns()
        elapsed = (close_ns - open_ns) / 1e9
        cpu = [
            (b.user + b.system - a.user - a.system) / elapsed * 100
            for a, b in zip(cpu0, (p.cpu_times() for p in procs), strict=False)
        ]
        r1 = router.cpu_times()
        d1 = drivers.cpu_s()
        rss = [p.memory_info().rss / 2**20 for p in procs]
        router_rss = router.memory_info().rss / 2**20
        res = drivers.result()
    window = res.window(open_ns, close_ns)
    total = int(window.sum())
    lats = res.latencies_s(window)
    return {
        "robots": n,
        "robots_per_process": per_process,
        "processes": len(cpu),
        "drivers": len(drivers.procs),
        "cpu_per_robot_pct": float(np.sum(cpu)) / n,
        "messages": total,
        "received": int(lats.size),
        "loss": total - int(lats.size),
        "offered_hz": total / elapsed,
        "cpu_per_localisation_pct": float(np.mean(cpu)),
        # per sample that made an odom (an overloaded process takes only some)
        "localisation_us_per_sample": float(np.sum(cpu)) / 100 * elapsed / max(lats.size, 1) * 1e6,
        "router_cpu_pct": (r1.user + r1.system - r0.user - r0.system) / elapsed * 100,
        "drivers_cpu_pct": (d1 - d0) / elapsed * 100,
        "localisation_rss_mb_max": float(np.max(rss)),
        "router_rss_mb": router_rss,
        "rss_series": rss_series + [(elapsed, float(np.max(rss)))],
        **percentiles(lats),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="1,10,50,100")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument(
        "--robots-per-process",
        default="1,25",
        help="run every robot count with each of these (1: a process per robot; 0: as many as "
        "odos up chooses, localisation.robots_per_process = 0)",
    )
    ap.add_argument(
        "--repeat", type=int, default=1, help="run each configuration this many times in a row"
    )
    ap.add_argument("--no-memory", action="store_true", help="skip the memory-at-rest figure")
    ap.add_argument(
        "--compare-batching",
        action="store_true",
        help="run each fleet also with localisation.fleet_batch_period = 0 (a callback per "
        "sample), just before, for the ratio",
    )
    ap.add_argument("--name", default="scale", help="results file bench/results/NAME.json")
    args = ap.parse_args(argv)
    rest = {} if args.no_memory else memory_at_rest()
    print("resident memory at rest (MB):", ", ".join(f"{k} {v:.1f}" for k, v in rest.items()))
    rows = []
    for k in (int(x) for x in args.robots_per_process.split(",")):
        for n in (int(x) for x in args.robots.split(",")):
            if k != 1 and n <= 1:
                continue
            per = k or robots_per_process_for(n)  # 0: what odos up chooses by default
            # with --compare-batching, each run twice: a callback per sample, then batched
            periods = [0.0, None] if args.compare_batching and per > 1 else [None]
            for run in range(args.repeat):
                for period in periods:
                    r = run_robots(n, args.seconds, per_process=per, batch_period=period)
                    rows.append({**r, "run": run + 1, "chosen": k == 0})
                    rows[-1]["batched"] = per > 1 and period != 0.0
                    if period == 0.0:
                        base = rows[-1]["localisation_us_per_sample"]
                    elif len(periods) == 2:
                        rows[-1]["us / callback"] = rows[-1]["localisation_us_per_sample"] / base
                    rows[-1]["load"] = os.getloadavg()[0]
                    print(table(rows[-1:], [c for c in rows[-1] if c != "rss_series"]), flush=True)
    cols = [
        "robots",
        "run",
        "robots_per_process",
        "chosen",
        "batched",
        "processes",
        "loss",
        "offered_hz",
        "cpu_per_robot_pct",
        "localisation_us_per_sample",
        "us / callback",
        "router_cpu_pct",
        "drivers_cpu_pct",
        "p50_us",
        "p99_us",
        "localisation_rss_mb_max",
        "router_rss_mb",
        "load",
    ]
    print(table(rows, cols))
    print(f"written to {save(args.name, {'memory_at_rest_mb': rest, 'rows': rows})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
