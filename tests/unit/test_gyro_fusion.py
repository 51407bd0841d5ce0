"""Issue 15: the gyro's yaw rate fused with the wheels (a Kalman filter of heading and gyro bias,
slip gated by chi-square), proven on the simulated Puzzlebot's ticks and gyro through the one
replay the live service shares."""

import math
import re

import numpy as np
import pytest
from conftest import examples
from hypothesis import example, given, settings
from hypothesis import strategies as st

from odos.calibration import calibrate_gyro
from odos.odometry import GyroHeadingFilter, LocalisationParameters, replay
from odos.simulation import SimulationParameters, simulate_log
from odos.trajectory import ImuLog, evaluate


def simulate(seconds: float, seed: int = 1, path: str = "square", **sim):
    """Ticks at 100 Hz, a 100 Hz gyro (bias 0.5 deg/s plus a random walk, by default) and the
    true pose (heading unwrapped)."""
    return simulate_log(seconds, SimulationParameters(seed=seed, imu_rate_hz=100.0, **sim), path)


def heading_rms(est, truth) -> float:
    """deg: evaluate's heading APE (the truth interpolated at the estimate's stamps)."""
    return evaluate(est, truth)[0].ape_heading_rmse_deg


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
    assert fused.counters["gyro slip rejected"] >= 15 * bot.slip_events


@pytest.fixture(scope="module")
def scaled_run():
    """Five minutes: the scale is learnt (or calibrated) in the first turns; the slipping run
    above needs its ten (the threefold gain over the wheels needs its ~30 slip events)."""
    return simulate(300.0, slip_rate=0.05, gyro_scale_error=0.03)


def test_an_uncalibrated_three_percent_scale_is_never_worse_than_the_wheels(scaled_run):
    """The filter's scale state learns the 3 % in the turns (the gate alone would not cope)."""
    log, imu, truth, _ = scaled_run
    wheels, fused = replay(log, WHEELS, imu=imu), replay(log, FUSED, imu=imu)
    assert heading_rms(fused, truth) <= heading_rms(wheels, truth)

    def err(est):
        return np.abs(
            np.interp(np.arange(60, 301, 60), est.t, np.unwrap(est.theta))
            - np.interp(np.arange(60, 301, 60), truth.t, truth.theta)
        )

    assert np.all(err(fused) <= err(wheels) + 0.02)  # at every minute, not only on average
    assert heading_rms(fused, truth) * 3 <= heading_rms(wheels, truth)


def test_a_three_percent_scale_error_is_calibrated_back_to_the_threefold_gain(scaled_run):
    log, imu, truth, _ = scaled_run
    found = calibrate_gyro(imu, truth, fit_until_s=120.0)
    assert found["gyro_scale"].value == pytest.approx(1.03, rel=2e-3)
    assert found["gyro_bias"].value == pytest.approx(0.0087, abs=5e-4)
    calibrated = LocalisationParameters(
        kr=1e-4,
        kl=1e-4,
        imu_fusion="gyro",
        gyro_scale_std=0.0,
        gyro_scale=found["gyro_scale"].value,
        gyro_bias=found["gyro_bias"].value,
    )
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
    np.testing.assert_allclose(
        np.diff(np.unwrap(fused.theta[after])), np.diff(np.unwrap(wheels.theta[after])), atol=1e-12
    )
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


def test_the_heading_variance_is_true_its_nees_averages_one_over_many_runs():
    """Consistency: each run draws its gyro bias from the filter's own prior (a fixed bias
    would test one draw, not the filter); no slip events (those are gated, not Gaussian). The
    normalised error squared of the final heading, 1 DOF, summed over N runs is chi-square with
    N degrees of freedom: its mean lies in the two-sided 95 % interval (N = 100 runs of 30 s
    under --hypothesis-profile=full, 30 of 15 s in `make test`: a variance off by 2x is outside
    both; the consistency of a heading's variance holds at any length)."""
    from scipy.stats import chi2

    runs = max(30, examples(100))
    seconds = 30.0 if runs == 100 else 15.0
    rng = np.random.default_rng(0)
    values = []
    for run in range(runs):
        bias = rng.normal(0.0, FUSED.gyro_bias_initial_std)
        log, imu, truth, _ = simulate(seconds, seed=100 + run, gyro_bias=bias)
        est = replay(log, FUSED, imu=imu)
        err = math.remainder(est.theta[-1] - truth.theta[-1], 2 * math.pi)
        values.append(err * err / est.cov[-1, 2, 2])
    low, high = chi2.ppf([0.025, 0.975], runs) / runs
    assert low <= np.mean(values) <= high, (np.mean(values), low, high)
    assert not low <= 2.0 <= high and not low <= 0.5 <= high  # the power said above


def test_replay_and_calibrate_read_the_gyro_from_a_csv_column_a_csv_or_a_bag(tmp_path):
    """odos replay fuses the gyro of a wheel CSV's gz column, of a t,gz CSV or of a rosbag2 bag
    alike, with the library's (and the service's) one implementation; odos calibrate fits the
    gyro's scale and bias into the file --params-file reads."""

    from conftest import odos_cli

    from odos.bag import BagWriter
    from odos.config import load_config
    from odos.trajectory import read_pose_log, write_tum

    log, imu, truth, _ = simulate(120.0, slip_rate=0.05, gyro_scale_error=0.02)
    wheels = tmp_path / "wheels.csv"
    np.savetxt(
        wheels,
        np.column_stack([log.t, log.right, log.left]),
        fmt=["%.6f", "%d", "%d"],
        delimiter=",",
        header="t,ticks_r,ticks_l",
        comments="",
    )
    gz = tmp_path / "gz.csv"
    np.savetxt(
        gz, np.column_stack([imu.t, imu.gz]), fmt="%.9f", delimiter=",", header="t,gz", comments=""
    )
    with_column = tmp_path / "wheels_gz.csv"  # the gyro sampled with the wheels
    np.savetxt(
        with_column,
        np.column_stack([log.t, log.right, log.left, np.interp(log.t, imu.t, imu.gz)]),
        fmt=["%.6f", "%d", "%d", "%.9f"],
        delimiter=",",
        header="t,ticks_r,ticks_l,gz",
        comments="",
    )
    bag = BagWriter(tmp_path / "imu_bag")
    for t, g in zip(imu.t, imu.gz, strict=False):
        ns = int(round(t * 1e9))
        bag.write(
            "imu",
            "sensor_msgs/msg/Imu",
            ns,
            {
                "header": {
                    "stamp": {"sec": ns // 10**9, "nanosec": ns % 10**9},
                    "frame_id": "imu_link",
                },
                "orientation": {"w": 1.0},
                "angular_velocity": {"z": float(g)},
            },
        )
    bag.close()
    write_tum(tmp_path / "truth.tum", truth)

    def odos(*args):
        out = odos_cli(*args, timeout=120)
        assert out.returncode == 0, out.stderr
        return out.stdout

    fused = [
        "-p",
        "localisation.imu_fusion=gyro",
        "-p",
        "localisation.kr=1e-4",
        "-p",
        "localisation.kl=1e-4",
    ]
    expected = replay(log, FUSED, imu=imu)
    for name, extra in (("csv", ["--imu", str(gz)]), ("bag", ["--imu", str(tmp_path / "imu_bag")])):
        text = odos("replay", str(wheels), *extra, "--out", str(tmp_path / f"{name}.tum"), *fused)
        # every interval but the first (the gyro's first sample starts its stream: what came
        # before it is not known)
        assert re.search(r"gyro over (\d+) intervals", text).group(1) == str(len(log.t) - 2)
        got = read_pose_log(tmp_path / f"{name}.tum")
        np.testing.assert_allclose(got.theta, expected.theta, atol=1e-6)  # TUM's 9 digits
    text = odos("replay", str(with_column), "--out", str(tmp_path / "col.tum"), *fused)
    col = read_pose_log(tmp_path / "col.tum")
    assert heading_rms(col, truth) * 3 <= heading_rms(replay(log, WHEELS), truth)
    odos(
        "calibrate",
        str(wheels),
        str(tmp_path / "truth.tum"),
        "--imu",
        str(gz),
        "--fit-until",
        "60",
        "--out",
        str(tmp_path / "calib.toml"),
    )
    local = load_config(str(tmp_path / "calib.toml"), env={}).settings.localisation
    assert local.gyro_scale == pytest.approx(1.02, rel=2e-3)
    assert local.gyro_bias == pytest.approx(0.0087, abs=5e-4)
    assert local.gyro_scale_std == 0.0


def test_standing_still_the_bias_is_learnt_within_seconds():
    from odos.odometry import WheelOdometry

    log, imu, _, _ = simulate(10.0, path="none", gyro_bias=0.0087)
    odo = WheelOdometry(FUSED)
    g = 0
    learnt_at = None
    for t, right, left in zip(log.t, log.right, log.left, strict=False):
        while g < len(imu.t) and imu.t[g] <= t:
            odo.add_gyro(float(imu.t[g]), float(imu.gz[g]))
            g += 1
        odo.update_ticks(float(t), int(right), int(left))
        if learnt_at is None and abs(odo.gyro.bias - 0.0087) < 2e-4:
            learnt_at = float(t)
    assert learnt_at is not None and learnt_at < 2.0, learnt_at  # from a prior of 0 +- 0.02
    assert odo.gyro.bias == pytest.approx(0.0087, abs=2e-4)
    assert math.sqrt(odo.gyro.P[1, 1]) < 2e-4  # and the filter knows it


def test_a_restarted_service_continues_with_the_gyros_bias_and_covariance():
    import msgspec

    from odos.odometry import WheelOdometry

    log, imu, _, _ = simulate(5.0)
    odo = WheelOdometry(FUSED)
    g = 0
    for t, right, left in zip(log.t, log.right, log.left, strict=False):
        while g < len(imu.t) and imu.t[g] <= t:
            odo.add_gyro(float(imu.t[g]), float(imu.gz[g]))
            g += 1
        odo.update_ticks(float(t), int(right), int(left))
    state = msgspec.json.decode(msgspec.json.encode(odo.snapshot()))  # as the state file holds it
    again = WheelOdometry(FUSED)
    again.restore(state)
    assert (again.gyro.b, again.gyro.s, again.gyro.e) == (odo.gyro.b, odo.gyro.s, odo.gyro.e)
    np.testing.assert_array_equal(again.gyro.P, odo.gyro.P)
    assert again.gyro.bias != FUSED.gyro_bias  # something was learnt, and kept
    with pytest.raises(ValueError, match="gyro"):
        WheelOdometry(FUSED).restore({**state, "gyro": [0.0, float("nan")]})


_steps = st.lists(
    st.tuples(
        st.floats(0.002, 0.05),
        st.floats(-3.0, 3.0),
        st.floats(-0.05, 0.05),
        st.floats(0.0, 1e-4),
        st.booleans(),
    ),
    min_size=1,
    max_size=60,
)


@settings(max_examples=examples(60), deadline=None)
@given(_steps)
# standing still twice, no wheel noise: the heading's variance came out -5.2e-23 (roundoff)
@example([(0.00942543693155328, 0.0, 0.0, 0.0, False), (0.03125, 0.0, 0.0, 0.0, False)])
def test_property_the_covariance_stays_symmetric_and_positive_semidefinite(steps):
    """Whatever the gyro and the wheels say (agreeing, disagreeing, slipping, standing)."""
    f = GyroHeadingFilter(FUSED)
    t = 0.0
    f.add_gyro(t, 0.0)
    for dt, rate, disagree, var, moved in steps:
        f.add_gyro(t + dt, rate)
        f.step(t, t + dt, rate * dt + disagree, var, quantisation=1e-7, wheels_moved=moved)
        t += dt
        P = f.P
        np.testing.assert_allclose(P, P.T, atol=1e-18)
        assert np.linalg.eigvalsh(P).min() > -1e-12 * max(1.0, np.abs(P).max())
        assert f.heading_variance >= 0.0


@settings(max_examples=examples(60), deadline=None)
@given(st.lists(st.tuples(st.floats(0.002, 0.05), st.floats(-3.0, 3.0)), min_size=1, max_size=60))
def test_property_a_gyro_that_agrees_with_the_wheels_changes_nothing(steps):
    """A bias-free, scale-true gyro that says exactly what the wheels say: every fused heading
    change is the wheels' own, and the bias and scale stay at zero."""
    f = GyroHeadingFilter(LocalisationParameters(imu_fusion="gyro", gyro_bias=0.0))
    t = 0.0
    f.add_gyro(t, 0.0)
    for dt, rate in steps:
        f.add_gyro(t + dt, rate)
        step = f.step(t, t + dt, rate * dt, 1e-6, quantisation=0.0, wheels_moved=True)
        assert step.fused and not step.slip
        assert step.dtheta == pytest.approx(rate * dt, abs=1e-12)
        t += dt
    assert abs(f.b) < 1e-9 and abs(f.s) < 1e-9


@settings(max_examples=examples(60), deadline=None)
@given(st.lists(st.tuples(st.booleans(), st.floats(0.001, 0.03)), min_size=1, max_size=80))
def test_property_the_pairing_keeps_stamp_order_and_never_waits_past_max_delay(events):
    """Wheel samples come out in their stamp order, each either covered by a gyro sample at
    or after its stamp or released because a wheel sample max_delay newer came."""
    from odos.odometry import GyroPairing

    f = GyroHeadingFilter(FUSED)
    pairing = GyroPairing(f, max_delay=0.1)
    t_wheel = t_gyro = 0.0
    released = []
    newest = -1.0
    for is_gyro, dt in events:
        if is_gyro:
            t_gyro += dt
            f.add_gyro(t_gyro, 0.0)
            out = pairing.offer_gyro()
        else:
            t_wheel += dt
            newest = t_wheel
            out = pairing.offer_wheels(t_wheel, t_wheel)
        for stamp in out:
            covered = f.covered_until() is not None and f.covered_until() >= stamp
            assert covered or newest - stamp >= 0.1
        released += out
    assert released == sorted(released)
    assert all(newest - stamp < 0.1 for stamp, _ in pairing.pending)


@pytest.mark.parametrize("imu_rate_hz", [200.0, 150.0])
def test_a_gyro_at_another_rate_than_the_wheels_is_integrated_over_each_wheel_interval(imu_rate_hz):
    """200 Hz (two samples a wheel interval) and 150 Hz (samples straddling the wheels' stamps:
    their intervals are split by overlap)."""
    log, imu, truth, _ = simulate_log(
        300.0, SimulationParameters(seed=2, imu_rate_hz=imu_rate_hz, slip_rate=0.05)
    )
    assert heading_rms(replay(log, FUSED, imu=imu), truth) * 3 <= heading_rms(
        replay(log, WHEELS), truth
    )
