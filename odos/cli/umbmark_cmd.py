"""``odos umbmark`` (also ``odos calibrate umbmark``): UMBmark from tape-measure readings.

A step by step for a real Puzzlebot (Borenstein & Feng 1996):
1. Mark the start on the floor; the robot at it, heading along +x (y to its left).
2. Drive an L x L square by odometry (1-2 m sides are as good as 4 m): counter-clockwise,
   `odos topic pub` or your teleop stopping where odometry says each side ends; measure where
   it really stopped (x, y from the start mark, in the start's frame) and, if you can, its
   heading error. Repeat, say, 5 times; then the same clockwise.
3. `odos calibrate umbmark --side L --cw=X,Y[,DEG] ... --ccw=X,Y[,DEG] ... --out calib.toml`
   (eps = true - odometry; odometry's end is the start).
4. Drive a straight run by odometry and measure its true length: `--straight TRUE,ODOMETRY`
   gives the mean-radius scale a closed square cannot see.
5. `--params-file calib.toml`, and run the squares again: the re-run's corrections compound
   (the one-shot formulas are first order).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ..calibration import UmbmarkRun, umbmark
from ..config import add_config_arguments
from .common import CliError, check_fitted_kinematics, load


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "umbmark",
        help="wheel and track calibration from UMBmark squares "
        "measured with a tape (also: odos calibrate umbmark)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=(
            "example:\n  odos calibrate umbmark --side 2 --cw=0.031,-0.012,"
            "1.8 --ccw=-0.027,0.019,-1.1 --out calib.toml\n"
            "(write --cw=... with '=': the values may start with '-')\n\n"
            + __doc__.split("\n\n", 1)[1]
        ),
    )
    p.add_argument("--side", type=float, required=True, metavar="L", help="square side, m")
    p.add_argument(
        "--cw",
        action="append",
        default=[],
        metavar="X,Y[,DEG]",
        help="a clockwise run's end: true minus odometry, m (and deg)",
    )
    p.add_argument("--ccw", action="append", default=[], metavar="X,Y[,DEG]")
    p.add_argument(
        "--straight",
        metavar="TRUE,ODOMETRY",
        help="a straight run's true and odometry lengths, m (the mean-radius scale)",
    )
    p.add_argument("--out", default="calib.toml")
    add_config_arguments(p, ["kinematics"], zenoh=False)
    p.set_defaults(func=run)


def _run(direction: str, text: str) -> UmbmarkRun:
    try:
        parts = [float(v) for v in text.split(",")]
    except ValueError:
        raise CliError(f"--{direction} {text!r}: expected X,Y or X,Y,DEGREES") from None
    if len(parts) not in (2, 3):
        raise CliError(f"--{direction} {text!r}: expected X,Y or X,Y,DEGREES")
    return UmbmarkRun(
        direction, parts[0], parts[1], math.radians(parts[2]) if len(parts) == 3 else None
    )


def run(args: argparse.Namespace) -> int:
    kin = load(args).settings.kinematics
    runs = [_run("cw", t) for t in args.cw] + [_run("ccw", t) for t in args.ccw]
    scale = 1.0
    if args.straight:
        try:
            true, odo = (float(v) for v in args.straight.split(","))
            scale = true / odo
        except (ValueError, ZeroDivisionError):
            raise CliError(f"--straight {args.straight!r}: expected TRUE,ODOMETRY in m") from None
    r = umbmark(runs, args.side, kin.wheel_separation * kin.wheel_separation_multiplier, scale)
    # compound with what the squares were driven with, so a re-run refines the file
    right = kin.right_wheel_radius_multiplier * r.right_wheel_radius_multiplier
    left = kin.left_wheel_radius_multiplier * r.left_wheel_radius_multiplier
    sep = kin.wheel_separation_multiplier * r.wheel_separation_multiplier
    print(
        f"E_d {r.e_d:.4f}  E_b {r.e_b:.4f}  scale {scale:.4f} "
        f"({'end headings' if all(x.theta is not None for x in runs) else 'end positions'})"
    )
    print(
        f"right_wheel_radius_multiplier {right:.6f}\nleft_wheel_radius_multiplier  {left:.6f}"
        f"\nwheel_separation_multiplier   {sep:.6f}"
    )
    check_fitted_kinematics(
        {
            "right_wheel_radius_multiplier": right,
            "left_wheel_radius_multiplier": left,
            "wheel_separation_multiplier": sep,
        },
        args.out,
    )
    Path(args.out).write_text(
        f"# odos calibrate umbmark --side {args.side:g} ({len(runs)} runs)\n\n[kinematics]\n"
        f"right_wheel_radius_multiplier = {right!r}\nleft_wheel_radius_multiplier = {left!r}\n"
        f"wheel_separation_multiplier = {sep!r}\n"
    )
    print(f"written to {args.out}; drive the squares again with --params-file {args.out}")
    return 0
