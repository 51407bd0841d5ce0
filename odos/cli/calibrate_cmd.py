"""``odos calibrate LOG GROUND_TRUTH``: the time offset, and diff_drive_controller's multipliers
(wheel logs; the two-step least squares) or the scale and bias of v and w (body-twist logs) from a
pose reference, written as a TOML that ``--params-file`` reads unchanged."""

from __future__ import annotations

import argparse
from pathlib import Path

import msgspec
import numpy as np

from ..calibration import (
    calibrate_gyro,
    calibrate_twist,
    calibrate_wheels,
    estimate_time_offset,
    estimate_wheel_noise,
    twist_as_wheel_angles,
)
from ..config import add_config_arguments, flags_from_args
from ..odometry import format_defaults, replay
from ..trajectory import WheelLog, evaluate, read_pose_log, read_wheel_log
from .common import CliError, load, load_imu


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "calibrate",
        help="find the wheel multipliers, the wheel noise, the time offset and the gyro's scale "
        "and bias from ground truth",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="example:\n  odos calibrate wheels.csv mocap.tum --fit-until 20% --out calib.toml\n"
        "then: odos replay wheels.csv --params-file calib.toml --out est.tum",
    )
    p.add_argument("log", help="wheel log: t,ticks_r,ticks_l | t,phi_r,phi_l | t,wr,wl")
    p.add_argument("ground_truth", help="TUM, MRCLAM Groundtruth.dat or odos CSV")
    p.add_argument(
        "--fit-until",
        default="20%",
        metavar="S|P%",
        help="fit on the first S seconds or P percent of the log (default 20%%); the "
        "rest is for the before/after figures",
    )
    p.add_argument(
        "--window",
        type=float,
        default=4.0,
        metavar="S",
        help="length of the fitting windows (default 4 s)",
    )
    p.add_argument(
        "--imu",
        metavar="GYRO",
        help="a gyro log whose scale and bias to fit too: t,gz CSV or a rosbag2 bag "
        "with sensor_msgs/Imu (a gz column of the wheel log is used without this)",
    )
    p.add_argument("--out", default="calib.toml", help="TOML to write (default calib.toml)")
    p.add_argument(
        "--plot",
        metavar="PNG",
        help="draw the part not fitted: truth, before and after, and the errors",
    )
    add_config_arguments(p, ["kinematics", "localisation"], zenoh=False)
    p.set_defaults(func=run)


def _fit_until(text: str, duration: float) -> float:
    try:
        value = float(text[:-1]) / 100 * duration if text.endswith("%") else float(text)
    except ValueError:
        raise CliError(f"--fit-until {text!r}: seconds (300) or a percentage (20%)") from None
    if not 0 < value < duration:
        raise CliError(
            f"--fit-until {text}: must leave part of the {duration:.0f} s log "
            f"for the before/after check"
        )
    return value


def run(args: argparse.Namespace) -> int:
    log = read_wheel_log(args.log)
    truth = read_pose_log(args.ground_truth)
    imu = load_imu(args.imu) if args.imu else log.imu
    settings = load(args).settings
    nominal, local = settings.kinematics, settings.localisation
    given = flags_from_args(args)
    for key, value in format_defaults(log).items():  # a log of commands is read as commands
        if key not in given:
            name = key.split(".")[1]
            local = msgspec.structs.replace(local, **{name: type(getattr(local, name))(value)})
    fit = _fit_until(args.fit_until, float(log.t[-1] - log.t[0]))
    offset = estimate_time_offset(log, truth, nominal, until_s=fit)
    shifted = WheelLog(log.kind, log.t + offset, log.right, log.left, log.holds_commands)
    cal = (
        calibrate_wheels(shifted, truth, nominal, fit, window_s=args.window)
        if log.kind != "twist"
        else None
    )
    twist = (
        calibrate_twist(
            log,
            truth,
            msgspec.structs.replace(local, time_offset=offset),
            fit,
            window_s=args.window,
        )
        if log.kind == "twist"
        else {}
    )
    if cal is not None:
        noise = estimate_wheel_noise(shifted, truth, cal.kinematics(nominal), fit)
    else:  # a body-twist log: its wheels as the nominal kinematics and the fit turn it
        wheels = twist_as_wheel_angles(
            log,
            msgspec.structs.replace(
                local, time_offset=offset, **{k: e.value for k, e in twist.items()}
            ),
            nominal,
        )
        noise = estimate_wheel_noise(wheels, truth, nominal, fit)
    gyro = (
        calibrate_gyro(imu, truth, fit, window_s=args.window, time_offset=offset)
        if imu is not None
        else {}
    )
    held = log.t >= log.t[0] + fit
    part = WheelLog(log.kind, log.t[held], log.right[held], log.left[held])
    calibrated = cal.kinematics(nominal) if cal is not None else nominal
    before, est_before, ref = evaluate(replay(part, local, nominal), truth)
    fitted = msgspec.structs.replace(
        local, time_offset=offset, **{k: e.value for k, e in twist.items()}
    )
    after, est_after, _ = evaluate(replay(part, fitted, calibrated), truth)
    print(f"{'time_offset':<31} {offset:+.4f} s  (add to the log's stamps)")
    rows = (
        ()
        if cal is None
        else (
            ("right_wheel_radius_multiplier", cal.right_wheel_radius_multiplier),
            ("left_wheel_radius_multiplier", cal.left_wheel_radius_multiplier),
            ("wheel_separation_multiplier", cal.wheel_separation_multiplier),
        )
    )
    for name, e in rows:
        print(f"{name:<31} {e.value:.6f}  +- {e.std:.6f}")
    for name, e in [*twist.items(), *gyro.items()]:
        print(f"{name:<31} {e.value:+.6f}  +- {e.std:.6f}")
    # a zero estimate means noise below what the reference resolves: the configured value stays
    # (a zero covariance would claim certainty no robot has)
    noise_rows = [("kr", noise.kr), ("kl", noise.kl)]
    for name, e in noise_rows:
        if e.value > 0:
            print(f"{name:<31} {e.value:.3e}  +- {e.std:.1e} rad^2/rad (wheel noise)")
        else:
            print(f"{name:<31} below what the reference resolves: {getattr(local, name):g} kept")
    if cal is not None:
        print(
            f"condition number {cal.condition_number:.2f} over {cal.windows} windows of "
            f"{args.window:g} s in the first {cal.fit_until_s:.0f} s"
        )
    print(
        f"on the other {float(np.ptp(part.t)):.0f} s: APE {before.ape_rmse_m:.4f} m -> "
        f"{after.ape_rmse_m:.4f} m, RPE {before.rpe_per_m:.4f} -> {after.rpe_per_m:.4f} m/m"
    )
    lines = [
        "# odos calibrate "
        + " ".join([args.log, args.ground_truth, "--fit-until", args.fit_until]),
        f"# held-out APE {before.ape_rmse_m:.4f} m -> {after.ape_rmse_m:.4f} m",
        "",
        "[localisation]",
        f"time_offset = {offset!r}",
    ]
    lines += [
        f"{name} = {float(e.value)!r}  # +- {float(e.std):.2g}"
        for name, e in [*twist.items(), *gyro.items()]
    ]
    if gyro:  # a calibrated scale: the filter may trust the gyro in turns
        lines.append("gyro_scale_std = 0.0")
    lines += [
        f"{name} = {float(e.value)!r}  # +- {float(e.std):.2g}, rad^2/rad"
        for name, e in noise_rows
        if e.value > 0
    ]
    if rows:
        lines += ["", "[kinematics]"]
    lines += [f"{name} = {float(e.value)!r}  # +- {float(e.std):.2g}" for name, e in rows]
    Path(args.out).write_text("\n".join(lines) + "\n")
    if args.plot:
        from ..plotting import plot_calibration

        plot_calibration(
            est_before,
            est_after,
            truth,
            args.plot,
            title=f"{Path(args.log).name}: the part not fitted",
        )
        print(f"plot written to {args.plot}")
    print(f"written to {args.out} (use it with --params-file)")
    return 0
