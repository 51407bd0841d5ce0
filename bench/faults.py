"""Faults, measured (issue 12): under `odos up`, kill -9 each service and the router and time
how long until its output flows again, and how far the pose is from the ground truth after it;
and the cost of losing 20 % of the wheel samples (ticks), against the same run without loss.

    python -m bench.faults
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import psutil

from odos.odometry import integrate_samples
from odos.simulation import PuzzlebotSim, square_path

from .common import ROOT, free_port, save, session, table

OUTPUT = {
    "localisation": "puzzlebot/odom",
    "tf_tree": "puzzlebot/tf",
    "joint_states": "puzzlebot/joint_states",
    "encoder_bridge": "puzzlebot/odom",
    "router": "puzzlebot/odom",
}


def _child(log_dir: Path, service: str) -> psutil.Process:
    for p in psutil.process_iter(["cmdline"]):
        cmd = " ".join(p.info["cmdline"] or [])
        if f"services.{service}" in cmd and str(log_dir) in cmd:
            return p
    raise LookupError(service)


def kill_and_time(service: str) -> dict:
    import msgspec

    log_dir = Path(tempfile.mkdtemp(prefix="odos-faults-"))
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ODOS_")}
    env["ODOS_LOG_LEVEL"] = "WARNING"
    up = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "odos.cli",
            "up",
            "-l",
            f"tcp/127.0.0.1:{port}",
            "--log-dir",
            str(log_dir),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    try:
        while not up.stdout.readline().startswith("x "):
            if up.poll() is not None:
                raise RuntimeError("odos up did not start")
        s = session(f"tcp/127.0.0.1:{port}")
        got: dict[str, list] = {"out": [], "odom": [], "truth": {}}

        def on(sample):
            key = str(sample.key_expr)
            now = time.monotonic()
            if key == OUTPUT[service]:
                got["out"].append(now)
            if key in ("puzzlebot/odom", "puzzlebot/ground_truth"):
                d = msgspec.msgpack.decode(sample.payload.to_bytes())
                st = (d["header"]["stamp"]["sec"], d["header"]["stamp"]["nanosec"])
                p = (
                    d["pose"]["pose"]["position"]
                    if "covariance" in d["pose"]
                    else d["pose"]["position"]
                )
                if key == "puzzlebot/odom":
                    got["odom"].append((now, st, p["x"], p["y"]))
                else:
                    got["truth"][st] = (p["x"], p["y"])

        sub = s.declare_subscriber("puzzlebot/**", on)
        time.sleep(3.0)
        victim = _child(log_dir, service)
        t_kill = time.monotonic()
        victim.send_signal(signal.SIGKILL)
        deadline = t_kill + 20
        while time.monotonic() < deadline and not [t for t in got["out"] if t > t_kill + 0.05]:
            time.sleep(0.01)
        back = min([t for t in got["out"] if t > t_kill + 0.05], default=math.nan) - t_kill
        time.sleep(1.0)
        before = [o for o in got["odom"] if o[0] < t_kill][-1]
        after = [o for o in got["odom"] if o[0] > t_kill + back]
        errors = [
            math.hypot(o[2] - got["truth"][o[1]][0], o[3] - got["truth"][o[1]][1])
            for o in after[:5]
            if o[1] in got["truth"]
        ]
        sub.undeclare()
        s.close()
        return {
            "killed": service,
            "output back s": back,
            "odom jump m": math.hypot(after[0][2] - before[2], after[0][3] - before[3])
            if after
            else math.nan,
            "error to truth after m": max(errors) if errors else math.nan,
        }
    finally:
        up.send_signal(signal.SIGINT)
        up.wait(30)


def loss_cost(fraction: float = 0.2, seconds: float = 120.0, seed: int = 3) -> dict:
    """A simulated square run at 100 Hz with ticks; drop ``fraction`` of the samples at random
    and integrate both: with cumulative ticks a lost sample loses no distance."""
    sim = PuzzlebotSim()
    rows = [sim.reading()]
    for k in range(int(seconds * 100)):
        v, w = square_path(k / 100, 1.0, 0.2, 0.5)
        rows.append(sim.step(0.01, v, w))
    keep = np.random.default_rng(seed).random(len(rows)) >= fraction
    keep[0] = keep[-1] = True
    full = integrate_samples(((r.t, r.right_ticks, r.left_ticks) for r in rows), "ticks")
    lossy = integrate_samples(
        ((r.t, r.right_ticks, r.left_ticks) for r, k in zip(rows, keep, strict=False) if k), "ticks"
    )
    return {
        "lost fraction": 1 - keep.mean(),
        "samples": len(rows),
        "final pose difference um": 1e6
        * float(math.hypot(full.x[-1] - lossy.x[-1], full.y[-1] - lossy.y[-1])),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--services", default="localisation,encoder_bridge,tf_tree,joint_states,router")
    args = ap.parse_args(argv)
    rows = [kill_and_time(s) for s in args.services.split(",")]
    print(table(rows, list(rows[0])))
    loss = loss_cost()
    print(table([loss], list(loss)))
    print(f"written to {save('faults', {'kills': rows, 'loss': loss})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
