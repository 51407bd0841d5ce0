"""Gyro fusion on the simulated Puzzlebot (issue 15): heading RMS error and position APE, wheels
alone against fused, over 600 s of the square with slip events, an uncalibrated 3 % gyro scale,
the same after odos calibrate, no slip, and standing still a minute. Ratios are in the same run.

    python -m bench.imu [--plot docs/imu_fusion.png]
"""

from __future__ import annotations

import argparse
import math

from odos.calibration import calibrate_gyro
from odos.odometry import LocalisationParameters, replay
from odos.simulation import SimulationParameters, simulate_log
from odos.tf import wrap_angle
from odos.trajectory import evaluate, interpolate_pose

from .common import save, table

WHEELS = LocalisationParameters(kr=1e-4, kl=1e-4)  # the simulator's wheel noise
FUSED = LocalisationParameters(kr=1e-4, kl=1e-4, imu_fusion="gyro")


def scenario(name: str, seconds: float, sim: dict, path: str = "square", calibrate=False):
    log, imu, truth, bot = simulate_log(
        seconds, SimulationParameters(imu_rate_hz=100.0, **sim), path
    )
    fused_cfg = FUSED
    if calibrate:
        found = calibrate_gyro(imu, truth, fit_until_s=120.0)
        fused_cfg = LocalisationParameters(
            kr=1e-4,
            kl=1e-4,
            imu_fusion="gyro",
            gyro_scale=found["gyro_scale"].value,
            gyro_bias=found["gyro_bias"].value,
            gyro_scale_std=0.0,
        )
    wheels, fused = replay(log, WHEELS, imu=imu), replay(log, fused_cfg, imu=imu)
    m_wheels, m_fused = evaluate(wheels, truth)[0], evaluate(fused, truth)[0]
    final = wrap_angle(fused.theta[-1] - interpolate_pose(truth, fused.t[-1:]).theta[0])
    row = {
        "scenario": name,
        "slip events": bot.slip_events,
        "heading rms wheels [deg]": m_wheels.ape_heading_rmse_deg,
        "heading rms fused [deg]": m_fused.ape_heading_rmse_deg,
        "ratio": m_wheels.ape_heading_rmse_deg / max(m_fused.ape_heading_rmse_deg, 1e-12),
        "APE wheels [m]": m_wheels.ape_rmse_m,
        "APE fused [m]": m_fused.ape_rmse_m,
        "final heading fused [deg]": math.degrees(abs(float(final))),
        "slip gated": fused.counters.get("gyro slip rejected", 0),
    }
    return row, (truth, wheels, fused)


def fusion_cost(seconds: float = 120.0, repeats: int = 3) -> dict:
    """The live integrator's cost per wheel sample with and without the filter: the per-sample
    engine (the service's) on one log, best of ``repeats``, alternated."""
    import time

    log, imu, _, _ = simulate_log(seconds, SimulationParameters(imu_rate_hz=100.0))
    best = {"wheels": math.inf, "fused": math.inf}
    for _ in range(repeats):
        for name, cfg in (("wheels", WHEELS), ("fused", FUSED)):
            t0 = time.perf_counter()
            replay(log, cfg, engine="per-sample", imu=imu)
            best[name] = min(best[name], (time.perf_counter() - t0) / len(log.t))
    return {
        "wheels_us": best["wheels"] * 1e6,
        "fused_us": best["fused"] * 1e6,
        "ratio": best["fused"] / best["wheels"],
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plot", metavar="PNG", help="draw the slip scenario")
    args = ap.parse_args(argv)
    slip = {"slip_rate": 0.05}
    rows, runs = [], {}
    for name, seconds, sim, path, cal in (
        ("slip", 600.0, slip, "square", False),
        ("slip + 3 % scale", 600.0, {**slip, "gyro_scale_error": 0.03}, "square", False),
        ("slip + 3 % scale, calibrated", 600.0, {**slip, "gyro_scale_error": 0.03}, "square", True),
        ("no slip", 600.0, {}, "square", False),
        ("standing 60 s", 60.0, {}, "none", False),
    ):
        row, runs[name] = scenario(name, seconds, sim, path, cal)
        rows.append(row)
    columns = list(rows[0])
    print(table(rows, columns))
    cost = fusion_cost()
    print(
        f"per-sample cost, fused / wheels alone (same log, same process): {cost['ratio']:.2f}x "
        f"({cost['fused_us']:.1f} us vs {cost['wheels_us']:.1f} us)"
    )
    print(f"results: {save('imu', {'rows': rows, 'cost': cost})}")
    if args.plot:
        from odos.plotting import plot_heading_fusion

        truth, wheels, fused = runs["slip"]
        plot_heading_fusion(
            truth,
            {"wheels alone": wheels, "wheels + gyro": fused},
            args.plot,
            title="600 s square, 38 slip events, gyro bias 0.5 deg/s",
        )
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
