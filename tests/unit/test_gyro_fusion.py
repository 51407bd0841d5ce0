"""Issue 15: the gyro's yaw rate fused with the wheels (a Kalman filter of heading and gyro bias,
slip gated by chi-square), proven on the simulated Puzzlebot's ticks and gyro through the one
replay the live service shares."""

import math

import numpy as np
import pytest

from odos.calibration import calibrate_gyro
from odos.odometry import GyroHeadingFilter, LocalisationParameters, replay
from odos.simulation import PATHS, PuzzlebotSim, SimulationParameters
from odos.trajectory import ImuLog, Trajectory, WheelLog, evaluate


def simulate(seconds: float, seed: int = 1, path: str = "square", **sim):
    """Ticks at 100 Hz, a 100 Hz gyro (bias 0.5 deg/s plus a random walk, by default) and the
    true pose (heading unwrapped)."""
    p = SimulationParameters(seed=seed, imu_rate_hz=100.0, **sim)
    bot = PuzzlebotSim(parameters=p)
    rows, truth, gyro = [bot.reading()], [(0.0, 0.0, 0.0, 0.0)], []
    for _ in range(int(seconds * 100)):
        v, w = PATHS[path](bot.t, 1.0, 0.2, 0.5)
        rows.append(bot.step(0.01, v, w))
        truth.append((bot.t, bot.x, bot.y, bot.heading))
        gyro += bot.gyro_samples()
    log = WheelLog("ticks", np.array([r.t for r in rows]),
                   np.array([r.right_ticks for r in rows]), np.array([r.left_ticks for r in rows]))
    return log, ImuLog(*map(np.array, zip(*gyro))), Trajectory(*map(np.array, zip(*truth))), bot


def heading_rms(est, truth) -> float:
    err = np.unwrap(est.theta) - np.interp(est.t, truth.t, truth.theta)
    err = (err + math.pi) % (2 * math.pi) - math.pi
    return float(np.sqrt(np.mean(err ** 2)))


WHEELS = LocalisationParameters(kr=1e-4, kl=1e-4)  # the simulator's wheel noise
FUSED = LocalisationParameters(kr=1e-4, kl=1e-4, imu_fusion="gyro")


@pytest.fixture(scope="module")
def slipping_run():
    return simulate(600.0, slip_rate=0.05)


def test_fusion_cuts_the_heading_error_of_slip_at_least_threefold(slipping_run):
    log, imu, truth, bot = slipping_run
    assert bot.slip_events > 20
    wheels, fused = replay(log, WHEELS, imu=imu), replay(log, FUSED, imu=imu)
    assert heading_rms(fused, truth) * 3 <= heading_rms(wheels, truth)
    assert evaluate(fused, truth)[0].ape_rmse_m < evaluate(wheels, truth)[0].ape_rmse_m
    # most slipping samples were gated out (each event is 30 samples), and counted
    assert fused.counters["slip rejected"] >= 15 * bot.slip_events


def test_a_three_percent_scale_error_is_calibrated_back_to_the_threefold_gain():
    log, imu, truth, _ = simulate(600.0, slip_rate=0.05, gyro_scale_error=0.03)
    found = calibrate_gyro(imu, truth, fit_until_s=120.0)
    assert found["gyro_scale"].value == pytest.approx(1.03, rel=2e-3)
    assert found["gyro_bias"].value == pytest.approx(0.0087, abs=5e-4)
    calibrated = LocalisationParameters(kr=1e-4, kl=1e-4, imu_fusion="gyro", gyro_scale_std=0.0,
                                        gyro_scale=found["gyro_scale"].value,
                                        gyro_bias=found["gyro_bias"].value)
    wheels = replay(log, WHEELS, imu=imu)
    assert heading_rms(replay(log, calibrated, imu=imu), truth) * 3 <= heading_rms(wheels, truth)


def test_standing_still_a_minute_the_biased_gyro_moves_the_heading_less_than_a_tenth_degree():
    log, imu, truth, _ = simulate(60.0, path="none", gyro_bias=0.0087)
    fused = replay(log, FUSED, imu=imu)
    assert abs(math.degrees(fused.theta[-1])) < 0.1
    # the gyro integrated alone would be 0.52 rad (30 deg) off: the bias is what the filter took
    assert float(np.sum(imu.gz) * 0.01) == pytest.approx(0.52, abs=0.02)


def test_bad_gyro_samples_are_refused_with_their_reason_and_leave_the_filter_alone():
    f = GyroHeadingFilter(FUSED)
    assert f.add_gyro(1.0, 0.1) == ""
    before = (f.b, f.P.copy(), list(f.samples))
    assert "not finite" in f.add_gyro(1.01, float("nan"))
    assert "angular_velocity.z 100 rad/s beyond max_gyro_rate" in f.add_gyro(1.02, 100.0)
    assert "out-of-order" in f.add_gyro(0.5, 0.1)
    assert f.add_gyro(1.0, 0.1) == "duplicate stamp"
    assert (f.b, list(f.samples)) == (before[0], before[2])
    np.testing.assert_array_equal(f.P, before[1])


def test_when_the_gyro_stops_the_wheels_go_on_alone_without_a_jump():
    log, imu, truth, _ = simulate(60.0)
    cut = imu.t < 30.0
    fused = replay(log, FUSED, imu=ImuLog(imu.t[cut], imu.gz[cut]))
    wheels = replay(log, WHEELS)
    after = fused.t > 30.5
    # after the cut every heading step is the wheels' step: no jump, no gyro
    np.testing.assert_allclose(np.diff(np.unwrap(fused.theta[after])),
                               np.diff(np.unwrap(wheels.theta[after])), atol=1e-12)
    step = np.abs(np.diff(np.unwrap(fused.theta)))
    assert step.max() < 0.02  # 0.5 rad/s * 10 ms is 0.005: nothing near a jump


def test_wheel_samples_wait_for_the_gyro_by_stamps_not_arrival():
    from odos.odometry import GyroPairing
    f = GyroHeadingFilter(FUSED)
    pairing = GyroPairing(f, max_delay=0.1)
    assert pairing.offer_wheels(1.00, "a") == []  # no gyro yet: it waits
    f.add_gyro(0.99, 0.0)
    assert pairing.offer_gyro() == []  # 0.99 does not cover 1.00
    f.add_gyro(1.01, 0.0)
    assert pairing.offer_gyro() == ["a"]
    assert pairing.offer_wheels(1.02, "b") == []
    assert pairing.offer_wheels(1.12, "c") == ["b"]  # the gyro is late: b goes on alone
