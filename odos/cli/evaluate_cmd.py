"""``odos eval ESTIMATE GROUND_TRUTH``: APE, RPE per metre, final error, error after 60 s."""

from __future__ import annotations

import argparse
import json
import math

from ..plotting import plot_evaluation as plot
from ..trajectory import evaluate, read_pose_log, write_tum
from .common import check_outputs, positive_number


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "eval",
        help="compare an estimate with ground truth (evo's APE and RPE definitions)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="example:\n  odos eval est.tum Robot1_Groundtruth.dat --plot robot1.png",
    )
    p.add_argument("estimate", help="TUM or odos replay CSV")
    p.add_argument("ground_truth", help="TUM or MRCLAM RobotN_Groundtruth.dat")
    p.add_argument("--plot", metavar="PNG", help="draw both paths and the error over time")
    p.add_argument(
        "--horizon",
        type=positive_number,
        default=60.0,
        metavar="S",
        help="report the error this long after the start (default 60 s)",
    )
    p.add_argument(
        "--no-align",
        action="store_true",
        help="do not place the estimate at the ground truth's first pose",
    )
    p.add_argument("--json", action="store_true", help="print the metrics as JSON")
    p.add_argument(
        "--export-gt",
        metavar="TUM",
        help="write the ground truth at the estimate's stamps (the pairs used here), so "
        "evo sees the same pairs",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    check_outputs(
        {"--plot": args.plot, "--export-gt": args.export_gt}, [args.estimate, args.ground_truth]
    )
    est = read_pose_log(args.estimate)
    gt = read_pose_log(args.ground_truth)
    m, est_a, ref = evaluate(est, gt, horizon_s=args.horizon, align=not args.no_align)
    if args.json:
        # strict JSON: a metric that does not exist (NaN, inf) is null, never NaN
        finite = {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in m.as_dict().items()
        }
        print(json.dumps(finite, indent=2, allow_nan=False))
    else:

        def f(v, unit):
            return "n/a" if math.isnan(v) else f"{v:.4f} {unit}"

        print(f"samples           {m.samples} over {m.duration_s:.1f} s, {m.distance_m:.2f} m")
        print(f"pairing           {m.association}")
        print(
            f"APE (RMSE)        {f(m.ape_rmse_m, 'm')}  (max {m.ape_max_m:.4f} m, mean "
            f"{m.ape_mean_m:.4f}, median {m.ape_median_m:.4f}, std {m.ape_std_m:.4f})"
        )
        print(f"APE heading       {f(m.ape_heading_rmse_deg, 'deg')} (RMSE)")
        print(
            f"RPE per metre     {f(m.rpe_per_m, 'm/m')}  heading "
            f"{f(m.rpe_heading_deg_per_m, 'deg/m')}"
        )
        print(
            f"final error       {f(m.final_error_m, 'm')}  ({m.final_error_percent:.2f} % of "
            f"distance)"
        )
        print(
            f"error after {m.horizon_s:.0f} s  {f(m.error_after_horizon_m, 'm')}  "
            f"(windowed mean {f(m.windowed_error_after_horizon_m, 'm')})"
        )
    if args.export_gt:
        write_tum(args.export_gt, ref)
        print(f"paired ground truth written to {args.export_gt}")
    if args.plot:
        cov = None
        plot(est_a, ref, args.plot, title=args.estimate, cov=cov)
        print(f"plot written to {args.plot}")
    return 0
