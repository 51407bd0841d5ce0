"""``odos replay INPUT --out OUT``: the live integrator, offline.

A speed sample (``t,wr,wl``, ``t,v,w``, MRCLAM) applies to the interval that ends at its stamp
by default (``--speed-applies-to previous_interval``: what an encoder reports); logs of commands
such as MRCLAM's are better read with ``next_interval`` (the command holds until the next one).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..localisation.core import odometry_config
from ..logs import LogFormatError, WheelLog, interpolate_pose, read_pose_log, read_wheel_log, \
    write_csv, write_tum
from ..odometry import OdometryConfig, Status, Trajectory, WheelOdometry, integrate_batch
from ..odometry.batch import STATUS_CODE
from ..runtime import add_config_arguments
from .common import CliError, load, progress

BATCH_ABOVE = 10_000  # samples; --engine auto uses the vectorised path for longer logs


def replay(log: WheelLog, cfg: OdometryConfig, engine: str = "auto") -> Trajectory:
    if engine == "batch" or (engine == "auto" and len(log.t) > BATCH_ABOVE):
        return integrate_batch(log.t, log.right, log.left, log.kind, cfg)
    odo = WheelOdometry(cfg)
    update = {"ticks": odo.update_ticks, "angles": odo.update_angles, "speeds": odo.update_speeds,
              "twist": odo.update_twist}[log.kind]
    rows = []
    cast = int if log.kind == "ticks" else float
    for t, a, b in progress(zip(log.t.tolist(), log.right.tolist(), log.left.tolist()),
                            total=len(log.t), desc="replay", unit="sample"):
        u = update(t, cast(a), cast(b))
        if u.status is not Status.REJECTED:
            rows.append((t, odo.x, odo.y, odo.theta, odo.v, odo.w, odo.cov, STATUS_CODE[u.status]))
    if not rows:
        return Trajectory.concatenate([], odo.counters)
    cols = list(zip(*rows))
    return Trajectory(*(np.array(c) for c in cols[:6]), np.array(cols[6]),
                      np.array(cols[7], dtype=np.uint8), odo.counters)


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "replay", help="integrate a wheel or twist log offline (the live service's integrator)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos replay wheels.csv --out est.tum\n"
               "  odos replay Robot1_Odometry.dat --out est.csv --integration-method rk2 \\\n"
               "      --initial-from Robot1_Groundtruth.dat --speed-applies-to next_interval")
    p.add_argument("input", help="CSV (t,wr,wl | t,ticks_r,ticks_l | t,phi_r,phi_l | t,v,w) "
                                 "or MRCLAM RobotN_Odometry.dat")
    p.add_argument("--out", required=True, help="output: .tum or .csv")
    p.add_argument("--engine", choices=["auto", "batch", "per-sample"], default="auto",
                   help=f"vectorised or per-sample path (auto: batch above {BATCH_ABOVE} samples)")
    p.add_argument("--initial-from", metavar="GROUND_TRUTH",
                   help="start at the ground truth's pose at the first stamp (TUM or MRCLAM)")
    add_config_arguments(p, ["kinematics", "localisation"], zenoh=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix not in (".tum", ".csv"):
        raise CliError(f"--out {args.out}: the name must end in .tum or .csv")
    try:
        log = read_wheel_log(args.input)
    except LogFormatError as exc:
        raise CliError(str(exc)) from None
    if args.initial_from:
        try:
            gt = read_pose_log(args.initial_from)
        except LogFormatError as exc:
            raise CliError(str(exc)) from None
        start = interpolate_pose(gt, log.t[:1])
        args.param = (args.param or []) + [f"localisation.initial_x={float(start.x[0])!r}",
                                           f"localisation.initial_y={float(start.y[0])!r}",
                                           f"localisation.initial_yaw={float(start.theta[0])!r}"]
    cfg = odometry_config(load(args).settings)
    t0 = time.perf_counter()
    traj = replay(log, cfg, args.engine)
    elapsed = time.perf_counter() - t0
    if out.suffix == ".tum":
        write_tum(out, traj.t, traj.x, traj.y, traj.theta)
    else:
        write_csv(out, traj.t, traj.x, traj.y, traj.theta, traj.v, traj.w, traj.cov)
    c = traj.counters
    print(f"{args.input}: {len(log.t)} samples ({log.kind}) -> {len(traj)} poses in {out}; "
          f"{c.get('rejected', 0)} rejected, {c.get('gaps', 0)} gaps, {c.get('resets', 0)} resets;"
          f" {len(log.t) / max(elapsed, 1e-9):,.0f} samples/s")
    return 0
