"""CPU per wheel sample in every process of the pipeline, and where it goes.

psutil CPU times (user + system) of the router, localisation, tf_tree and joint_states (or the
container that holds the three) over a fixed window while the benchmark publishes N robots'
wheel samples at 100 Hz each, divided by the samples published in the window. The same for a
raw hop (router only: publisher -> router -> subscriber) and a null relay (a Python service
that republishes bytes). Layouts, all in the same run:

- ``baseline``: the three services as separate processes, from a git worktree of main before
  this work (``--baseline REV``; default: the parent of the commit that added the container);
- ``apart``: the same layout from this tree;
- ``compose``: this tree's container (``odos up --compose``), as many robots per process
  as odos up chooses by default (localisation.robots_per_process = 0: 25 to 100 per core);
- ``raw2``: the raw hop through a robot's router joined to the unit's (router.connect): what
  one more router on the path costs (``raw2 - raw``).

With more than one robot, localisation serves 25 robots per process (fleet mode) in the other
layouts; tf_tree and joint_states then run once per robot in ``baseline`` and ``apart``.
The breakdown per stage (cProfile around every subscription callback, ODOS_PROFILE) is of one
robot; the profiler inflates what it measures, so it gives proportions.

    python -m bench.cost [--robots 1,25,100] [--seconds 5] [--apart-max 25]
"""

from __future__ import annotations

import argparse
import os
import pstats
import subprocess
import tempfile
import time
from pathlib import Path

import psutil

from odos.odometry.parameters import robots_per_process_for
from odos.runtime import ServiceGroup

from .common import ROOT, free_port, save, session, table
from .drive import Drivers

RATE_HZ = 100.0
PER_PROCESS = 25
STAGES = ("dispatch", "decode", "update", "message build", "encode", "put", "bookkeeping")


def baseline_tree(rev: str | None) -> Path:
    """A worktree of ``rev`` (default: main before the container) in a temporary folder."""
    if rev is None:
        added = subprocess.run(
            ["git", "log", "--diff-filter=A", "--format=%H", "--", "services/container/service.py"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.split()
        rev = f"{added[-1]}^" if added else "HEAD"
    path = Path(tempfile.mkdtemp(prefix="odos-baseline-"))
    subprocess.run(
        ["git", "worktree", "add", "--detach", str(path), rev],
        cwd=ROOT,
        capture_output=True,
        check=True,
    )
    return path


def remove_tree(path: Path) -> None:
    subprocess.run(
        ["git", "worktree", "remove", "--force", str(path)], cwd=ROOT, capture_output=True
    )


def groups(n: int, per_process: int = PER_PROCESS) -> list[list[str]]:
    names = [f"robot{i}" for i in range(n)]
    return [names[a : a + per_process] for a in range(0, n, per_process)]


def fleet_args(names: list[str]) -> list[str]:
    if len(names) == 1:
        return ["--ns", names[0]]
    return ["--ns", names[0], "-p", "localisation.namespaces=" + ",".join(names)]


def start_layout(g: ServiceGroup, endpoint: str, layout: str, n: int, profile_dir: Path | None):
    """Start the processes of ``layout``; returns [(role, Popen)] and the services to wait for."""
    procs = []

    def env(name: str):
        if profile_dir is None:
            return None
        return {"ODOS_PROFILE": str(profile_dir / f"{name}-{len(procs)}.prof")}

    def svc(role: str, *args: str):
        procs.append((role, g.start_service(role, "-e", endpoint, *args, env=env(role))))

    if layout == "relay":
        procs.append(
            (
                "null_relay",
                g.start(
                    "null_relay",
                    [
                        "-m",
                        "bench.null_relay",
                        "-e",
                        endpoint,
                        "--from",
                        "*/wheels",
                        "--to",
                        "bench/relayed",
                    ],
                    env=env("null_relay"),
                ),
            )
        )
        return procs, ["null_relay"]
    if layout in ("raw", "raw2"):
        return procs, []
    if layout == "compose":  # as many robots per container as odos up chooses by default
        for names in groups(n, robots_per_process_for(n)):
            svc("container", *fleet_args(names))
        return procs, ["localisation", "tf_tree", "joint_states"]
    for names in groups(n):
        svc("localisation", *fleet_args(names))
    for i in range(n):
        svc("tf_tree", "--ns", f"robot{i}")
        svc("joint_states", "--ns", f"robot{i}")
    return procs, ["localisation", "tf_tree", "joint_states"]


def measure(
    layout: str,
    tree: Path,
    n: int,
    seconds: float,
    profile_dir: Path | None = None,
) -> dict:
    log_dir = tempfile.mkdtemp(prefix=f"odos-cost-{layout}-")
    env = {"ODOS_LOG_LEVEL": "WARNING", "PYTHONPATH": str(tree)}
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with ServiceGroup(log_dir, env=env, cwd=tree, clean_env=True) as g:
        # the baseline runs as it ran, with Zenoh's runtimes as that tree left them (this
        # process's own session set odos's choice, which its children would inherit)
        if layout == "baseline":
            g.env.pop("ZENOH_RUNTIME", None)
        router = g.start_router(endpoint)
        procs, wanted = start_layout(g, endpoint, layout, n, profile_dir)
        tx_endpoint = endpoint
        if layout == "raw2":  # a robot's router joined to the unit's: one more router hop
            tx_endpoint = f"tcp/127.0.0.1:{free_port()}"
            procs.append(
                ("robot router", g.start_router(tx_endpoint, "-p", f"router.connect={endpoint}"))
            )
        rx = session(endpoint)
        try:
            if wanted:  # by counting tokens: the baseline tree's token keys may differ
                wait_tokens(g, rx, 1 + (1 if layout == "relay" else len(wanted) * n))  # + router
            if layout == "raw2":  # until the robot's router routes to the unit's subscriber
                wait_matching(tx_endpoint, "robot0/wheels", rx)
        finally:
            rx.close()
        out_key = {"raw": "{ns}/wheels", "raw2": "{ns}/wheels", "relay": "bench/relayed"}.get(
            layout, "{ns}/odom"
        )
        warm_ticks = int(RATE_HZ)  # 1 s of samples before the window opens
        ticks = warm_ticks + int(seconds * RATE_HZ)
        # the robots in processes of their own (bench.drive): the benchmark's Python is not
        # what is measured; raw2's robots publish into the robot's router
        drivers = Drivers(g, endpoint, n, ticks, RATE_HZ, out_key, tx_endpoint=tx_endpoint)
        watched = [("router", router)] + procs
        ps = [(role, psutil.Process(p.pid)) for role, p in watched]
        drivers.sleep_until(drivers.at(warm_ticks))
        cpu0 = [(role, p.cpu_times()) for role, p in ps]
        open_ns = time.perf_counter_ns()
        drivers.sleep_until(drivers.at(ticks))
        cpu1 = [(role, p.cpu_times()) for role, p in ps]
        close_ns = time.perf_counter_ns()
        res = drivers.result()
    elapsed = (close_ns - open_ns) / 1e9
    window = res.window(open_ns, close_ns)
    sent_window = int(window.sum())
    if "{ns}" in out_key:
        got = int((window & (res.recv > 0)).sum())
    else:  # the relay's one output key: what arrived in the window
        got = res.counted_in(open_ns, close_ns)
    per_role: dict[str, float] = {}
    for (role, a), (_, b) in zip(cpu0, cpu1, strict=True):
        used = b.user + b.system - a.user - a.system
        per_role[role] = per_role.get(role, 0.0) + used / sent_window * 1e6
    return {
        "layout": layout,
        "robots": n,
        "samples": sent_window,
        "samples_total": int((res.sent > 0).sum()),
        "outputs": got,
        "offered_hz": sent_window / elapsed,
        "us_per_sample": per_role,
        "total_us": sum(per_role.values()),
        "load": os.getloadavg()[0],
    }


def wait_tokens(g: ServiceGroup, rx, count: int, timeout: float = 300.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        g.check_running()
        replies = list(rx.liveliness().get("odos/alive/**", timeout=2.0))
        if sum(r.ok is not None for r in replies) >= count:
            return
        time.sleep(0.2)
    raise TimeoutError(f"fewer than {count} liveliness tokens after {timeout:.0f} s")


def wait_matching(endpoint: str, key: str, rx, timeout: float = 30.0) -> None:
    sub = rx.declare_subscriber("*/wheels", lambda _s: None)
    probe = session(endpoint)
    try:
        pub = probe.declare_publisher(key)
        deadline = time.monotonic() + timeout
        while not pub.matching_status.matching and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        probe.close()
        sub.undeclare()


def stage_of(entry: tuple[str, int, str]) -> str:
    """Which stage a profiled function's own time belongs to."""
    path, _, func = entry
    text = f"{path}:{func}"
    if "Publisher" in func and "put" in func or func == "put" and "ros2" in path:
        return "put"
    if "codec.py" in path and func == "decode" or "Decoder" in func or "to_bytes" in func:
        return "decode"
    if "codec.py" in path and func == "encode" or "Encoder" in func or "cdr.py" in path:
        return "encode"
    if "odos/odometry" in path or func in ("update", "offer_wheels", "stamp_of"):
        return "update"
    if any(s in text for s in ("core.py:message", "from_odometry", "from_wheels", "odos/tf/")):
        return "message build"
    if any(
        s in func
        for s in ("reject", "warn_limited", "save", "monotonic", "time", "Counter", "__setitem__")
    ):
        return "bookkeeping"
    return "dispatch"


def breakdown(profile_dir: Path, samples: int) -> dict[str, dict[str, float]]:
    """us per sample in each stage, per service (summed over its profiled processes), under
    cProfile (own time of the functions called from the subscription callbacks)."""
    out: dict[str, dict[str, float]] = {}
    for path in sorted(profile_dir.glob("*.prof")):
        role = path.name.split("-")[0]
        stats = pstats.Stats(str(path)).stats  # {(file, line, func): (cc, nc, tt, ct, callers)}
        row = out.setdefault(role, dict.fromkeys(STAGES, 0.0))
        for entry, (_, _, tottime, _, _) in stats.items():
            row[stage_of(entry)] += tottime / samples * 1e6
    return out


def stage_table(plain: dict, profiled: dict, stages: dict[str, dict[str, float]]) -> list[dict]:
    """Each process's CPU per sample of the run without the profiler (``plain``), split into
    what Zenoh does outside the Python callbacks (receive, send, its threads: the profiled
    run's CPU per sample less the callbacks' profiled time) and the stages of the callbacks,
    in the profile's proportions. The router runs no Python: all of it is Zenoh's."""
    rows = []
    for role, total in plain["us_per_sample"].items():
        py = stages.get(role, {})
        inside = sum(py.values())
        outside = max(profiled["us_per_sample"].get(role, 0.0) - inside, 0.0)
        outside = min(outside, total)
        scale = (total - outside) / inside if inside else 0.0
        rows.append(
            {
                "layout": plain["layout"],
                "process": role,
                "total us": total,
                "zenoh (outside callbacks)": outside if inside else total,
                **{k: v * scale for k, v in py.items()},
            }
        )
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robots", default="1,25,100")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument(
        "--apart-max",
        type=int,
        default=25,
        help="run the separate-process layouts up to this many robots (2 processes a robot)",
    )
    ap.add_argument("--baseline", default=None, help="git revision of the baseline")
    args = ap.parse_args(argv)
    base = baseline_tree(args.baseline)
    rows = []
    try:
        print(f"machine load at start: {os.getloadavg()[0]:.1f}", flush=True)
        for n in (int(x) for x in args.robots.split(",")):
            for layout, tree in (
                ("raw", ROOT),
                ("raw2", ROOT),
                ("relay", ROOT),
                ("baseline", base),
                ("apart", ROOT),
                ("compose", ROOT),
            ):
                if layout in ("baseline", "apart") and n > args.apart_max:
                    continue
                if layout in ("raw", "raw2", "relay") and n > 1 and n != 100:
                    continue
                # CPU times tick in 10 ms: one robot needs a longer window to resolve 10 us
                r = measure(layout, tree, n, args.seconds * (3 if n == 1 else 1))
                rows.append(r)
                print(
                    f"{layout:9s} robots {n:4d}: {r['total_us']:8.1f} us per sample "
                    + " ".join(f"{k} {v:.1f}" for k, v in r["us_per_sample"].items())
                    + f" (outputs {r['outputs']} of {r['samples']}, load {r['load']:.1f})",
                    flush=True,
                )
        profiles = {}
        stage_rows: list[dict] = []
        plain = {(r["layout"], r["robots"]): r for r in rows}
        for layout in ("raw", "relay", "apart", "compose"):
            d = Path(tempfile.mkdtemp(prefix=f"odos-prof-{layout}-"))
            r = measure(layout, ROOT, 1, args.seconds * 3, profile_dir=d)
            profiles[layout] = breakdown(d, r["samples_total"])
            if (layout, 1) in plain:
                stage_rows += stage_table(plain[(layout, 1)], r, profiles[layout])
    finally:
        remove_tree(base)
    by = {(r["layout"], r["robots"]): r for r in rows}
    table_rows = []
    for r in rows:
        b = by.get(("baseline", r["robots"]))
        table_rows.append(
            {
                "layout": r["layout"],
                "robots": r["robots"],
                **{
                    k: r["us_per_sample"].get(k)
                    for k in (
                        "router",
                        "robot router",
                        "localisation",
                        "tf_tree",
                        "joint_states",
                        "container",
                        "null_relay",
                    )
                },
                "total us": r["total_us"],
                "/ baseline": r["total_us"] / b["total_us"] if b else None,
                "outputs": f"{r['outputs']}/{r['samples']}",
            }
        )
    cols = [
        "layout",
        "robots",
        "router",
        "robot router",
        "localisation",
        "tf_tree",
        "joint_states",
        "container",
        "null_relay",
        "total us",
        "/ baseline",
        "outputs",
    ]
    print(table(table_rows, cols))
    print(
        "\nper stage, 1 robot: CPU-us per sample of the run without the profiler; the part in"
        " the Python callbacks split in cProfile's proportions"
    )
    print(
        table(stage_rows, ["layout", "process", "total us", "zenoh (outside callbacks)", *STAGES])
    )
    print(f"written to {save('cost', {'rows': rows, 'profiles': profiles, 'stages': stage_rows})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
