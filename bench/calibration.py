"""Calibration (issue 25): the coverage of odos calibrate's +- over many simulated runs (the
test's 100, here 400 of 60 s and 100 of 180 s), the old least-squares +- on the same runs, the
multipliers and held-out APE of a fit over several runs, and body-twist logs against the plain
windowed least squares (simulator with injected errors, MRCLAM's five robots).

    python -m bench.calibration
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from odos.calibration import FitRun, calibrate_wheel_runs
from odos.calibration.wheels import _heading_rows, _lstsq, _prepare
from odos.odometry import KinematicsParameters, replay
from odos.trajectory import evaluate

from .common import save, table

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "unit"))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from test_calibration_runs import (  # noqa: E402  (the tests' own runs: the same cases, more)
    TRUTH,
    mixed,
    run,
    square,
    twist_comparison,
    twist_logs,
)


def coverage(seconds: float, runs: int, seed0: int) -> list[dict]:
    """Share of runs whose truth lies within 1 and 2 sigma, per multiplier, for odos's +- and
    for the least squares' own (the heading step's, as the old odos printed it)."""
    z, z_old = [], []
    for seed in range(seed0, seed0 + runs):
        log, gt = run(seconds, mixed, seed)
        c = calibrate_wheel_runs([FitRun(log, gt)], KinematicsParameters())
        est = [
            c.right_wheel_radius_multiplier,
            c.left_wheel_radius_multiplier,
            c.wheel_separation_multiplier,
        ]
        z.append([(e.value - t) / e.std for e, t in zip(est, TRUTH, strict=True)])
        # the old +-: (A'A)^-1 times the residual variance, the windows taken as independent
        a, y = _heading_rows([_prepare(FitRun(log, gt), KinematicsParameters(), 4.0)])
        (jr, jl), (sr, sl) = _lstsq(a, y)
        z_old.append([(est[0].value - TRUTH[0]) / (est[0].value * sr / jr)])
    z, z_old = np.abs(np.array(z)), np.abs(np.array(z_old))
    rows = []
    for k, name in enumerate(("right", "left", "separation")):
        rows.append(
            {
                "runs": f"{runs} x {seconds:.0f} s",
                "multiplier": name,
                "inside 1 sigma %": 100 * float(np.mean(z[:, k] < 1)),
                "inside 2 sigma %": 100 * float(np.mean(z[:, k] < 2)),
                "RMS z": float(np.sqrt(np.mean(z[:, k] ** 2))),
            }
        )
    rows.append(
        {
            "runs": f"{runs} x {seconds:.0f} s",
            "multiplier": "right, old +-",
            "inside 1 sigma %": 100 * float(np.mean(z_old[:, 0] < 1)),
            "inside 2 sigma %": 100 * float(np.mean(z_old[:, 0] < 2)),
            "RMS z": float(np.sqrt(np.mean(z_old[:, 0] ** 2))),
        }
    )
    return rows


def several_runs() -> list[dict]:
    """Two 70 s squares (one each way) fitted together, a 60 s mixed run held out."""
    fit = [run(70.0, square(1), 1, offset=0.08), run(70.0, square(-1), 2, offset=0.08)]
    held_log, held_gt = run(60.0, mixed, 3, offset=0.08)
    from odos.trajectory import WheelLog

    def shifted(log):
        return WheelLog(log.kind, log.t + 0.08, log.right, log.left)

    c = calibrate_wheel_runs([FitRun(shifted(lg), gt) for lg, gt in fit], KinematicsParameters())
    kin = c.kinematics(KinematicsParameters())
    before = evaluate(replay(shifted(held_log)), held_gt)[0].ape_rmse_m
    after = evaluate(replay(shifted(held_log), kinematics=kin), held_gt)[0].ape_rmse_m
    return [
        {
            "right": f"{c.right_wheel_radius_multiplier.value:.5f} +- "
            f"{c.right_wheel_radius_multiplier.std:.5f}",
            "left": f"{c.left_wheel_radius_multiplier.value:.5f} +- "
            f"{c.left_wheel_radius_multiplier.std:.5f}",
            "separation": f"{c.wheel_separation_multiplier.value:.5f} +- "
            f"{c.wheel_separation_multiplier.std:.5f}",
            "held-out APE nominal m": before,
            "held-out APE calibrated m": after,
        }
    ]


def twist() -> list[dict]:
    rows = []
    for name, log, gt in twist_logs():
        nominal, ours, plain = twist_comparison(log, gt)
        rows.append(
            {
                "log": name,
                "nominal APE m": nominal,
                "plain least squares APE m": plain,
                "odos calibrate APE m": ours,
                "odos / plain": ours / plain,
            }
        )
    return rows


def main(argv=None) -> None:
    t0 = time.time()
    cov = coverage(60.0, 400, 20000) + coverage(180.0, 100, 30000)
    print(table(cov, list(cov[0])))
    multi = several_runs()
    print(table(multi, list(multi[0])))
    tw = twist()
    print(table(tw, list(tw[0])))
    print(f"{time.time() - t0:.0f} s")
    save("calibration", {"coverage": cov, "several_runs": multi, "twist": tw})


if __name__ == "__main__":
    main()
