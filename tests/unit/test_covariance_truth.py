"""The covariance tells the truth (issue 11, point 5): with the wheel noise the model assumes
(slip on each wheel's rotation, variance k |dphi|), the normalised estimation error squared of
the (x, y, heading) pose averages 3 (its degrees of freedom) within 20 %, at 10, 100 and
1000 Hz alike. The true path integrates the slipped wheel rotations exactly; the estimate
integrates the measured ones, through the same odos integrator and covariance."""

import math

import numpy as np
import pytest

from odos.odometry import KinematicsParameters, LocalisationParameters, integrate_batch

K = 2e-4  # rad^2 per rad of wheel rotation, both in the simulated slip and in the model
RUNS = 300
SECONDS = 20.0


def nees_at(rate_hz: float, seed: int, model=(K, K), truth=(K, K)) -> float:
    """The mean NEES of the final pose over RUNS runs whose wheels slip with ``truth`` = (kr, kl)
    while the covariance assumes ``model``."""
    rng = np.random.default_rng(seed)
    n = int(SECONDS * rate_hz)
    t = np.arange(n + 1) / rate_hz
    # an arc then a tighter arc the other way: both wheels, different speeds
    half = n // 2
    speed_r = np.where(np.arange(n + 1) < half, 5.0, 2.0)
    speed_l = np.where(np.arange(n + 1) < half, 3.0, 4.5)
    dt = 1.0 / rate_hz
    local = LocalisationParameters(kr=model[0], kl=model[1], max_gap=1.0)
    kin = KinematicsParameters()
    est = integrate_batch(t, speed_r, speed_l, "speeds", local)
    values = []
    for _ in range(RUNS):
        slip_r = rng.normal(0.0, np.sqrt(truth[0] * np.abs(speed_r * dt)))
        slip_l = rng.normal(0.0, np.sqrt(truth[1] * np.abs(speed_l * dt)))
        true = integrate_batch(
            t,
            speed_r + slip_r / dt,
            speed_l + slip_l / dt,
            "speeds",
            LocalisationParameters(kr=0.0, kl=0.0, max_gap=1.0),
            kin,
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


@pytest.mark.parametrize("rate_hz", [10, 100, 1000])
def test_nees_averages_three_at_every_rate(rate_hz):
    assert nees_at(rate_hz, seed=rate_hz) == pytest.approx(3.0, rel=0.2)
