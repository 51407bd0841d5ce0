"""``odos replay INPUT --out OUT``: the live integrator, offline.

A speed sample (``t,wr,wl``, ``t,v,w``, MRCLAM) applies to the interval that ends at its stamp
by default (``--speed-applies-to previous_interval``: what an encoder reports); logs of commands
such as MRCLAM's are better read with ``next_interval`` (the command holds until the next one).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from ..config import add_config_arguments, flags_from_args
from ..odometry import BATCH_ABOVE, ENGINES, choose_engine, format_defaults, fuses_gyro, replay
from ..trajectory import (
    interpolate_pose,
    read_pose_log,
    read_wheel_log,
    write_csv,
    write_npz,
    write_tum,
)
from .common import CliError, check_outputs, load, load_imu, progress

#: .npz: numpy's binary columns, for long logs (10 M poses: ~1 s against a minute of text)
WRITERS = {".tum": write_tum, ".csv": write_csv, ".npz": write_npz}


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="integrate a wheel or twist log offline (the live service's integrator)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos replay wheels.csv --out est.tum\n"
        "  odos replay Robot1_Odometry.dat --out est.csv --integration-method rk2 \\\n"
        "      --initial-from Robot1_Groundtruth.dat --speed-applies-to next_interval",
    )
    p.add_argument(
        "input",
        help="CSV (t,wr,wl | t,ticks_r,ticks_l | t,phi_r,phi_l | t,v,w) "
        "or MRCLAM RobotN_Odometry.dat, or a .npz with arrays of those names",
    )
    p.add_argument("--out", required=True, help="output: .tum, .csv or .npz (binary, fast)")
    p.add_argument(
        "--imu",
        metavar="GYRO",
        help="a gyro log to fuse (turns localisation.imu_fusion=gyro on): t,gz CSV or a "
        "rosbag2 bag with sensor_msgs/Imu (a gz column of the wheel log is used "
        "with -p localisation.imu_fusion=gyro)",
    )
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="auto",
        help=f"vectorised or per-sample path (auto: batch above {BATCH_ABOVE} samples)",
    )
    p.add_argument(
        "--initial-from",
        metavar="GROUND_TRUTH",
        help="start at the ground truth's pose at the first stamp (TUM or MRCLAM)",
    )
    add_config_arguments(p, ["kinematics", "localisation"], zenoh=False)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix not in WRITERS:
        raise CliError(f"--out {args.out}: the name must end in .tum, .csv or .npz")
    check_outputs(
        {"--out": args.out},
        [args.input, args.imu, args.initial_from, args.params_file],
    )
    log = read_wheel_log(args.input)
    imu = load_imu(args.imu) if args.imu else None
    if args.initial_from:
        gt = read_pose_log(args.initial_from)
        start = interpolate_pose(gt, log.t[:1])
        args.param = (args.param or []) + [
            f"localisation.initial_x={float(start.x[0])!r}",
            f"localisation.initial_y={float(start.y[0])!r}",
            f"localisation.initial_yaw={float(start.theta[0])!r}",
        ]
    given = flags_from_args(args)
    if args.imu:  # a gyro given on the command line is meant to be fused
        if given.get("localisation.imu_fusion", "gyro") != "gyro":
            raise CliError(
                f"--imu {args.imu} with localisation.imu_fusion="
                f"{given['localisation.imu_fusion']}: drop one (--imu turns the gyro fusion on)"
            )
        if "localisation.imu_fusion" not in given:
            args.param = (args.param or []) + ["localisation.imu_fusion=gyro"]
            print(f"{args.input}: --imu: localisation.imu_fusion=gyro")
    implied = {k: v for k, v in format_defaults(log).items() if k not in given}
    if implied:  # the format says what its samples mean, unless the user said otherwise
        args.param = (args.param or []) + [f"{k}={v}" for k, v in implied.items()]
        print(
            f"{args.input}: a log of commands: "
            f"{', '.join(f'{k}={v}' for k, v in implied.items())} (override with -p)"
        )
    settings = load(args).settings
    gyro = fuses_gyro(log, settings.localisation, imu)
    engine = choose_engine(len(log.t), args.engine, gyro)
    if settings.localisation.imu_fusion == "gyro" and not gyro:
        print(f"{args.input}: imu_fusion = gyro but no gyro (--imu or a gz column): wheels alone")
    t0 = time.perf_counter()
    traj = replay(
        log,
        settings.localisation,
        settings.kinematics,
        engine,
        progress=lambda it, n: progress(it, total=n, desc="replay", unit="sample"),
        imu=imu,
    )
    elapsed = time.perf_counter() - t0
    WRITERS[out.suffix](out, traj)
    c = traj.counters
    print(
        f"{args.input}: {len(log.t)} samples ({log.kind}, {engine} engine) -> {len(traj)} "
        f"poses in {out}; "
        f"{c.get('rejected', 0)} rejected, {c.get('gaps', 0)} gaps, {c.get('resets', 0)} resets, "
        f"{c.get('resynchronised', 0)} resyncs;"
        + (
            f" gyro over {c.get('gyro fused', 0) + c.get('gyro slip rejected', 0)} intervals "
            f"({c.get('gyro slip rejected', 0)} with a wheel slipping: gated), wheels alone over "
            f"{c.get('gyro wheels alone', 0)};"
            if gyro
            else ""
        )
        + f" {len(log.t) / max(elapsed, 1e-9):,.0f} samples/s"
    )
    for note in traj.notes:
        print(f"{args.input}: {note}")
    if (back := traj.first_step_back()) is not None:
        # every pose kept (a restarted source's run is the rest of the log), and said
        print(
            f"{out}: not in time order from pose {back + 1} (t = {traj.t[back]:.3f} s after "
            f"{traj.t[:back].max():.3f} s): the log changes clock there (a restarted source); "
            f"odos eval and TUM tools read one clock: split the log there"
        )
    if gyro and not c.get("gyro fused", 0) + c.get("gyro slip rejected", 0):
        imu_t = (imu or log.imu).t
        print(
            f"{args.input}: the gyro's stamps ({imu_t[0]:.3f} .. {imu_t[-1]:.3f} s) cover none "
            f"of the wheels' ({log.t[0]:.3f} .. {log.t[-1]:.3f} s): wheels alone"
        )
    return 0
