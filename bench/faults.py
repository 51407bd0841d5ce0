"""Faults, measured (issues 12 and 19): under `odos up`, kill -9 each service and the router,
SIGSTOP some (odos up must notice a process that stops answering, kill and restart it), and
kill the router again and again; per fault, how long until its output flows again and how far
the pose is from the ground truth after it; and the cost of losing 20 % of the wheel samples
(ticks), against the same run without loss.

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
import threading
import time
from pathlib import Path

import numpy as np
import psutil

from odos.odometry import integrate_samples
from odos.runtime.processes import port_in_use
from odos.simulation import PuzzlebotSim, square_path

from .common import ROOT, free_port, save, session, table, up_child

OUTPUT = {
    "localisation": "puzzlebot/odom",
    "tf_tree": "puzzlebot/tf",
    "joint_states": "puzzlebot/joint_states",
    "encoder_bridge": "puzzlebot/odom",
    "router": "puzzlebot/odom",
}


class _Run:
    """`odos up` on a free port with a subscriber that keeps odom, ground truth and the killed
    service's output arrival times."""

    def __init__(self, service: str, up_args: tuple[str, ...] = ()):
        import msgspec

        self.service = service
        self.log_dir = Path(tempfile.mkdtemp(prefix="odos-faults-"))
        port = free_port()
        self.endpoint = f"tcp/127.0.0.1:{port}"
        env = {k: v for k, v in os.environ.items() if not k.startswith("ODOS_")}
        env["ODOS_LOG_LEVEL"] = "WARNING"
        self.up = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "odos.cli",
                "up",
                "-l",
                f"tcp/127.0.0.1:{port}",
                "--log-dir",
                str(self.log_dir),
                "--startup-timeout",
                "120",
                *up_args,
            ],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
            env=env,
        )
        while not self.up.stdout.readline().startswith("x "):
            if self.up.poll() is not None:
                raise RuntimeError("odos up did not start")
        threading.Thread(target=lambda: [None for _ in self.up.stdout], daemon=True).start()
        self.s = session(f"tcp/127.0.0.1:{port}")
        self.got: dict = {"out": [], "odom": [], "truth": {}}

        def on(sample):
            key = str(sample.key_expr)
            now = time.monotonic()
            if key == OUTPUT[service]:
                self.got["out"].append(now)
            if key in ("puzzlebot/odom", "puzzlebot/ground_truth"):
                d = msgspec.msgpack.decode(sample.payload.to_bytes())
                st = (d["header"]["stamp"]["sec"], d["header"]["stamp"]["nanosec"])
                pose = d["pose"]["pose"] if "covariance" in d["pose"] else d["pose"]
                p, q = pose["position"], pose["orientation"]
                yaw = 2 * math.atan2(q["z"], q["w"])
                if key == "puzzlebot/odom":
                    self.got["odom"].append((now, st, p["x"], p["y"], yaw))
                else:
                    self.got["truth"][st] = (p["x"], p["y"], yaw)

        self.sub = self.s.declare_subscriber("puzzlebot/**", on)

    def fault(self, kind: str) -> dict:
        """kill -9 (``kill``) or SIGSTOP (``stop``: odos up must notice) the service; returns
        how long until its output flows again and how far the pose is from the truth after."""
        got = self.got
        victim = up_child(self.log_dir, self.service)
        t0 = time.monotonic()
        n_out = len(got["out"])
        victim.send_signal(signal.SIGKILL if kind == "kill" else signal.SIGSTOP)
        if kind == "kill":
            victim.wait(10)
        deadline = t0 + 60
        gone = t0
        if kind == "stop":  # until odos up has noticed and killed it
            while _running(victim):
                if time.monotonic() > deadline:
                    victim.send_signal(signal.SIGCONT)  # never noticed: thaw it
                    break
                time.sleep(0.02)
            gone = time.monotonic()
        back = listening = math.nan
        while time.monotonic() < deadline:
            if self.service == "router" and math.isnan(listening) and port_in_use(self.endpoint):
                listening = time.monotonic() - t0  # the new router accepts connections
            later = [t for t in got["out"][n_out:] if t > gone + 0.05]
            if later:
                back = later[0] - t0
                break
            time.sleep(0.02)
        time.sleep(1.0)
        before = [o for o in got["odom"] if o[0] < t0][-1]
        after = [o for o in got["odom"] if o[0] > t0 + (0 if math.isnan(back) else back)]
        errors = [
            math.hypot(o[2] - got["truth"][o[1]][0], o[3] - got["truth"][o[1]][1])
            for o in after[:50]
            if o[1] in got["truth"]
        ]
        row = {
            "fault": f"{kind} {self.service}",
            "output back s": back,
            "odom jump m": math.hypot(after[0][2] - before[2], after[0][3] - before[3])
            if after
            else math.nan,
            "error to truth after m": max(errors) if errors else math.nan,
        }
        if self.service == "router":
            row["router listening after s"] = listening
        return row

    def close(self) -> None:
        self.sub.undeclare()
        self.s.close()
        self.up.send_signal(signal.SIGINT)
        self.up.wait(60)


def _running(proc: psutil.Process) -> bool:
    try:
        return proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def kill_and_time(service: str, kind: str = "kill", up_args: tuple[str, ...] = ()) -> dict:
    run = _Run(service, up_args)
    try:
        time.sleep(3.0)
        return run.fault(kind)
    finally:
        run.close()


def router_kills(n: int = 10, interval_s: float = 3.0) -> list[dict]:
    """The router killed ``n`` times, ``interval_s`` after odom flows again each time: odos up
    must start it again every time (a service is given up on after 5 deaths in 60 s)."""
    run = _Run("router")
    rows = []
    try:
        time.sleep(3.0)
        for k in range(n):
            row = run.fault("kill")
            row["fault"] = f"kill router ({k + 1} of {n})"
            rows.append(row)
            if run.up.poll() is not None:
                break
            time.sleep(interval_s)
        alive = run.up.poll() is None
    finally:
        run.close()
    for row in rows:
        row["odos up running after"] = alive
    return rows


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
    ap.add_argument("--stops", default="localisation,tf_tree,router", help="SIGSTOP these")
    ap.add_argument("--router-kills", type=int, default=10)
    args = ap.parse_args(argv)
    rows = [kill_and_time(s) for s in args.services.split(",") if s]
    rows += [kill_and_time(s, "stop") for s in args.stops.split(",") if s]
    if rows:
        print(table(rows, list(rows[0])))
    kills = router_kills(args.router_kills) if args.router_kills else []
    if kills:
        print(table(kills, list(kills[0])))
    loss = loss_cost()
    print(table([loss], list(loss)))
    print(f"written to {save('faults', {'faults': rows, 'router_kills': kills, 'loss': loss})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
