"""Wheel noise from residuals (issue 11, point 5): kr and kl found by odos calibrate's estimator
on simulated 600 s runs of known, unequal noise (right 2e-4, left 1e-4 rad^2/rad; systematic
errors calibrated out first), and the NEES of 300 runs using them as the model (3 DOF: 3 is
right).

    python -m bench.noise
"""

from __future__ import annotations

import math

import numpy as np

from odos.calibration import calibrate_wheels, estimate_wheel_noise
from odos.odometry import KinematicsParameters, LocalisationParameters, integrate_batch
from odos.simulation import SimulationParameters, simulate_log
from odos.trajectory import Trajectory

from .common import save, table

TRUE = (2e-4, 1e-4)
SEEDS = (3, 11, 5, 8, 13, 21, 34)


def mixed_run(seed: int):
    """The mixed path of the calibration tests (straights, spins and arcs both ways) with ticks,
    unequal wheels, a wider track and motion capture of 1 mm / 0.3 deg."""
    p = SimulationParameters(
        seed=seed,
        noise_kr=TRUE[0],
        noise_kl=TRUE[1],
        imu_rate_hz=0.0,
        right_radius_error=0.008,
        left_radius_error=-0.005,
        separation_error=0.03,
    )
    phases = [(0.2, 0.0), (0.0, 1.0), (0.15, 0.6), (0.0, -1.0), (0.15, -0.6)]
    log, _, truth, _ = simulate_log(600.0, p, lambda t, *_: phases[int(t // 4) % 5])
    rng = np.random.default_rng(seed)
    noisy = Trajectory(
        truth.t,
        truth.x + rng.normal(0, 1e-3, len(truth.t)),
        truth.y + rng.normal(0, 1e-3, len(truth.t)),
        truth.theta + rng.normal(0, math.radians(0.3), len(truth.t)),
    )
    return log, noisy


def nees(model, seed: int, runs: int = 300, rate_hz: float = 100.0, seconds: float = 20.0):
    rng = np.random.default_rng(seed)
    n = int(seconds * rate_hz)
    t = np.arange(n + 1) / rate_hz
    speed_r = np.where(np.arange(n + 1) < n // 2, 5.0, 2.0)
    speed_l = np.where(np.arange(n + 1) < n // 2, 3.0, 4.5)
    dt = 1.0 / rate_hz
    est = integrate_batch(
        t, speed_r, speed_l, "speeds", LocalisationParameters(kr=model[0], kl=model[1], max_gap=1.0)
    )
    exact = LocalisationParameters(kr=0.0, kl=0.0, max_gap=1.0)
    values = []
    for _ in range(runs):
        true = integrate_batch(
            t,
            speed_r + rng.normal(0, np.sqrt(TRUE[0] * speed_r * dt)) / dt,
            speed_l + rng.normal(0, np.sqrt(TRUE[1] * speed_l * dt)) / dt,
            "speeds",
            exact,
        )
        e = np.array(
            [
                est.x[-1] - true.x[-1],
                est.y[-1] - true.y[-1],
                math.remainder(est.theta[-1] - true.theta[-1], 2 * math.pi),
            ]
        )
        values.append(float(e @ np.linalg.solve(est.cov[-1], e)))
    return float(np.mean(values))


def main(argv=None) -> int:
    rows = []
    nominal = KinematicsParameters()
    for seed in SEEDS:
        log, truth = mixed_run(seed)
        cal = calibrate_wheels(log, truth, nominal, fit_until_s=600.0)
        found = estimate_wheel_noise(log, truth, cal.kinematics(nominal), fit_until_s=600.0)
        rows.append(
            {
                "seed": seed,
                "kr / true": found.kr.value / TRUE[0],
                "kl / true": found.kl.value / TRUE[1],
                "kr std / kr": found.kr.std / found.kr.value,
                "NEES with found": nees((found.kr.value, found.kl.value), seed),
                "NEES with default 1e-3": nees((1e-3, 1e-3), seed),
            }
        )
    print(table(rows, list(rows[0])))
    print(f"results: {save('noise', {'rows': rows})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
