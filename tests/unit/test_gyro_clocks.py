"""The gyro's clock is checked against the wheels', no single gyro stamp locks its stream, a gyro
whose bias jumps is caught, and fusion begins and ends with hysteresis (issue 19, point 3)."""

from __future__ import annotations

import numpy as np
import pytest

from odos.odometry import (
    GyroHeadingFilter,
    GyroPairing,
    LocalisationParameters,
    WheelOdometry,
    replay,
)
from odos.odometry.gyro import BIAS_JUMP_WINDOW_S, FUSION_HOLD_S
from odos.simulation import SimulationParameters, simulate_log
from odos.trajectory import ImuLog, evaluate

WHEELS = LocalisationParameters(kr=1e-4, kl=1e-4)
FUSED = LocalisationParameters(kr=1e-4, kl=1e-4, imu_fusion="gyro")


def simulate(seconds: float, seed: int = 1, **sim):
    return simulate_log(seconds, SimulationParameters(seed=seed, imu_rate_hz=100.0, **sim))


def heading_error_deg(est, truth, after: float = 0.0) -> float:
    """The largest heading error (deg) of the estimate after ``after`` s."""
    t = est.t[est.t >= after]
    true = np.interp(t, truth.t, truth.theta)
    err = np.angle(np.exp(1j * (est.theta[est.t >= after] - true)))
    return float(np.degrees(np.abs(err).max()))


def _errors(est, truth, after: float) -> np.ndarray:
    keep = est.t >= after
    true = np.interp(est.t[keep], truth.t, truth.theta)
    return np.degrees(np.angle(np.exp(1j * (est.theta[keep] - true))))


def heading_rms_deg(est, truth, after: float = 0.0) -> float:
    return float(np.sqrt(np.mean(_errors(est, truth, after) ** 2)))


def final_error_deg(est, truth, after: float = 0.0) -> float:
    return float(abs(_errors(est, truth, after)[-1]))


@pytest.fixture(scope="module")
def run():
    return simulate(40.0)


def test_one_gyro_sample_a_million_seconds_ahead_changes_nothing(run):
    log, imu, _, _ = run
    i = len(imu.t) // 2
    t = np.insert(imu.t, i, imu.t[i - 1] + 1e6)
    gz = np.insert(imu.gz, i, 0.3)
    clean = replay(log, FUSED, imu=imu)
    glitch = replay(log, FUSED, imu=ImuLog(t, gz))
    np.testing.assert_array_equal(glitch.theta, clean.theta)
    assert glitch.counters["gyro rejected"] == 1
    assert glitch.counters["gyro fused"] == clean.counters["gyro fused"]


def test_a_gyro_stamp_far_ahead_never_becomes_the_reference_of_its_stream():
    f = GyroHeadingFilter(FUSED)
    assert f.add_gyro(10.0, 0.0) == ""
    assert f.add_gyro(10.0 + 1e6, 0.0, wheel_stamp=10.0) != ""  # ahead of the wheels: refused
    assert f.add_gyro(10.01, 0.0) == ""  # the stream goes on
    # with no wheel stamp to compare (no wheels yet), the one far stamp is taken; the genuine
    # stream is back after resync_samples samples, never "out of order" for good
    f.add_gyro(2e6, 0.0)
    reasons = [f.add_gyro(10.02 + k * 0.01, 0.0) for k in range(FUSED.resync_samples)]
    assert all(reasons[:-1]) and reasons[-1] == ""
    assert f.add_gyro(10.02 + FUSED.resync_samples * 0.01, 0.0) == ""


def live(log, imu, gyro_clock_ahead: float, cfg=FUSED):
    """Feed a run as the service receives it: every sample with its receipt time (its true
    time), the gyro's stamps ``gyro_clock_ahead`` s off; wheel samples wait in the pairing."""
    odo = WheelOdometry(cfg)
    pairing = GyroPairing(odo.gyro, cfg.imu_max_delay)
    thetas = []
    events = sorted(
        [(t, 0, (t, int(r), int(n))) for t, r, n in zip(log.t, log.right, log.left, strict=True)]
        + [(t, 1, (t + gyro_clock_ahead, g)) for t, g in zip(imu.t, imu.gz, strict=True)]
    )
    newest = None
    for received, kind, item in events:
        if kind == 0:
            newest = item[0]
            ready = pairing.offer_wheels(item[0], item)
        else:
            ready = [] if odo.add_gyro(*item, newest, received) else pairing.offer_gyro()
        for t, r, left in ready:
            odo.update_ticks(t, r, left, received=t)
            thetas.append(odo.theta)
    return odo, np.array(thetas)


def test_a_gyro_five_seconds_ahead_is_refused_and_never_overrides_the_wheels(run):
    log, imu, _, _ = run
    odo, thetas = live(log, imu, 5.0)
    wheels = replay(log, WHEELS, engine="per-sample")
    np.testing.assert_allclose(thetas, wheels.theta[: len(thetas)], atol=1e-12)
    assert odo.counters["gyro rejected"] == len(imu.t)
    assert "on another clock" in odo.gyro.diagnosis(odo.stamp)
    fine, _ = live(log, imu, 0.01)  # 10 ms off is no other clock: fused
    assert fine.counters["gyro rejected"] == 0 and fine.gyro.counters["fused"] > 1000


@pytest.mark.parametrize("step", [0.1, 0.3])
def test_a_bias_step_after_convergence_is_relearnt_and_the_heading_stays_near_the_wheels(step):
    """+0.1 and +0.3 rad/s on the gyro 20 s into a 60 s run (the old main: 17 and 116 deg)."""
    log, imu, truth, _ = simulate(60.0, seed=3)
    gz = imu.gz + np.where(imu.t > 20.0, step, 0.0)
    fused = replay(log, FUSED, imu=ImuLog(imu.t, gz))
    wheels = replay(log, WHEELS)
    assert fused.counters["gyro bias re-learnt"] >= 1
    # after the jump the heading error stays that of the wheels (RMS and final within 1 deg);
    # the gyro moved it wrongly for one detection window at most, then that was given back
    for stat in (heading_rms_deg, final_error_deg):
        assert stat(fused, truth, 20.0) < stat(wheels, truth, 20.0) + 1.0, stat.__name__
    transient = np.degrees(step * BIAS_JUMP_WINDOW_S)
    assert (
        heading_error_deg(fused, truth, 20.0) < heading_error_deg(wheels, truth, 20.0) + transient
    )


def test_slip_is_never_taken_for_a_bias_jump():
    log, imu, truth, _ = simulate(120.0, seed=5, slip_rate=0.05)
    fused = replay(log, FUSED, imu=imu)
    wheels = replay(log, WHEELS)
    assert fused.counters["gyro slip rejected"] > 0
    assert fused.counters["gyro bias re-learnt"] == 0
    assert (
        evaluate(fused, truth)[0].ape_heading_rmse_deg
        < evaluate(wheels, truth)[0].ape_heading_rmse_deg / 3
    )


def test_fusion_begins_and_ends_with_hysteresis_one_event_per_change_and_says_why():
    f = GyroHeadingFilter(FUSED)
    events = []

    def step(k):
        h = f.step((k - 1) * 0.01, k * 0.01, 0.0, 1e-8, 1e-8, wheels_moved=False)
        if h.event:
            events.append((round(k * 0.01, 2), h.event))

    f.add_gyro(0.0, 0.0)
    for k in range(1, 300):  # 3 s; under load every third gyro sample comes after its interval
        if k % 3:
            f.add_gyro(k * 0.01, 0.0)
            step(k)
        else:
            step(k)
            f.add_gyro(k * 0.01, 0.0)
    assert events == [(0.01, "fusing")]  # no flapping
    for k in range(300, 400):  # the gyro stops
        step(k)
    assert events[1:] == [(round(3.0 + FUSION_HOLD_S, 2), "lost")]
    assert f.diagnosis(3.99).startswith("stopped")
    for k in range(400, 500):  # it comes back, 0.3 s late
        f.add_gyro(k * 0.01 - 0.3, 0.0)
        step(k)
    assert f.diagnosis(4.99).startswith("late")
    assert [e for _, e in events] == ["fusing", "lost"]
    for k in range(500, 700):  # and catches up
        f.add_gyro(k * 0.01, 0.0)
        step(k)
    assert [e for _, e in events] == ["fusing", "lost", "fusing"]
    assert events[-1][0] == pytest.approx(5.0 + FUSION_HOLD_S, abs=0.011)


def test_the_simulated_gyro_has_a_bias_step_and_a_clock_of_its_own():
    """SimulationParameters.gyro_bias_step (rad/s, from gyro_bias_step_time s into the drive)
    and gyro_clock_offset (s ahead of the wheels), what the live tests drive localisation with
    (tests/system/test_imu.py); the first side of the square is straight (5 s), so the true
    rate is 0 and the step shows alone."""
    log, imu, _, _ = simulate(4.0, gyro_bias_step=0.3, gyro_bias_step_time=2.0)
    before = imu.gz[(imu.t > 0.5) & (imu.t < 2.0)].mean()
    after = imu.gz[imu.t > 2.0].mean()
    assert after - before == pytest.approx(0.3, abs=0.01)
    _, ahead, _, _ = simulate(4.0, gyro_clock_offset=5.0)
    np.testing.assert_allclose(ahead.t - imu.t, 5.0)
    np.testing.assert_array_equal(ahead.gz[imu.t < 2.0], imu.gz[imu.t < 2.0])


def test_the_running_sums_only_skip_steps_the_quarter_check_would_pass(monkeypatch):
    """Most fused steps end the bias-jump check on the window's running sums; with the sums
    made NaN (every step judged quarter by quarter, as before them) a run with a bias step and
    slip gives the very same poses, covariances and counters, to the last bit."""
    from odos.odometry import gyro

    log, imu, _, _ = simulate(60.0, seed=4, slip_rate=0.1)
    imu = ImuLog(imu.t, imu.gz + np.where(imu.t > 25.0, 0.1, 0.0))
    fast = replay(log, FUSED, imu=imu)

    def append_without_sums(self, *entry):
        self.entries.append(entry)
        self.innovation_sum = self.variance_sum = float("nan")

    monkeypatch.setattr(gyro._DisagreementWindow, "append", append_without_sums)
    judged = replay(log, FUSED, imu=imu)
    assert fast.counters["gyro bias re-learnt"] >= 1 and fast.counters["gyro slip rejected"] > 0
    assert fast.counters == judged.counters
    for name in ("t", "x", "y", "theta", "cov"):
        np.testing.assert_array_equal(getattr(fast, name), getattr(judged, name))
