"""The vectorised engine equals the per-sample one for every rule it re-implements (issue 13):
all input kinds, tick counters near their wrap at every width the configuration allows, wrapped
wheel angles, twist smoothing windows 1..10, a non-zero initial pose, and glitches (duplicate,
out-of-order and non-finite stamps or values, backwards time jumps, gaps). Compared: the rows,
their status codes, every counter, and every column (pose, twist, covariance)."""

import math

import numpy as np
from conftest import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from odos.odometry import KinematicsParameters, LocalisationParameters, replay
from odos.trajectory import WheelLog

GLITCHES = (
    "duplicate",
    "out_of_order",
    "nan_stamp",
    "nan_value",
    "jump_back",
    "gap",
    "spike",
    "counter_reset",
)


@st.composite
def logs(draw):
    kind = draw(st.sampled_from(["ticks", "angles", "speeds", "twist"]))
    n = draw(st.integers(2, 60))
    dt = np.array(draw(st.lists(st.floats(0.002, 0.05), min_size=n, max_size=n)))
    t = 100.0 + np.cumsum(dt)
    bits = draw(st.sampled_from([0, 8, 16, 32, 63, 64])) if kind == "ticks" else 32
    wrap = kind == "angles" and draw(st.booleans())
    rates = draw(
        st.lists(st.tuples(st.floats(-30, 30), st.floats(-30, 30)), min_size=n, max_size=n)
    )
    # a real gear ratio (43.7:1 on a 64-count encoder) as well as the Puzzlebot's whole 1632
    tpr = draw(st.sampled_from([1632.0, 2796.8, 90.25]))
    right, left = (np.array([r[i] for r in rates]) for i in (0, 1))
    if kind == "ticks":
        # start a few ticks below the counter's top, so the run crosses the wrap
        top = (1 << (bits - 1)) - 1 if bits else 1 << 40
        start_r, start_l = top - draw(st.integers(0, 50)), top - draw(st.integers(0, 50))
        steps_r = np.round(right * dt * tpr / (2 * math.pi)).astype(np.int64)
        steps_l = np.round(left * dt * tpr / (2 * math.pi)).astype(np.int64)
        raw_r = [start_r + int(c) for c in np.cumsum(steps_r)]
        raw_l = [start_l + int(c) for c in np.cumsum(steps_l)]
        wrapped = [
            (v + (1 << (bits - 1))) % (1 << bits) - (1 << (bits - 1)) if bits else v
            for v in raw_r + raw_l
        ]
        right = np.array(wrapped[:n], dtype=np.int64)
        left = np.array(wrapped[n:], dtype=np.int64)
    elif kind == "angles":
        right, left = np.cumsum(right * dt) + 3.0, np.cumsum(left * dt) - 2.0
        if wrap:
            right, left = ((a + math.pi) % (2 * math.pi) - math.pi for a in (right, left))
    elif kind == "twist":
        right, left = right * 0.02, left * 0.1  # v (m/s), w (rad/s)
    right = right.copy()
    t = t.copy()
    for _ in range(draw(st.integers(0, 4))):
        i = draw(st.integers(1, n - 1))
        g = draw(st.sampled_from(GLITCHES))
        if g == "duplicate":
            t[i] = t[i - 1]
        elif g == "out_of_order":
            t[i] = t[i - 1] - 0.001
        elif g == "nan_stamp":
            t[i] = math.nan
        elif g == "nan_value" and kind != "ticks":
            right[i] = math.nan
        elif g == "jump_back":
            t[i:] -= 5.0
        elif g == "gap":
            t[i:] += 0.8
        elif g == "spike":  # one reading no wheel can produce
            right[i] = right[i] + (10**6 if kind == "ticks" else 1e4)
        elif g == "counter_reset" and kind in ("ticks", "angles"):  # a restarted source
            right[i:] -= right[i]
            left[i:] -= left[i]
    local = LocalisationParameters(
        integration_method=draw(st.sampled_from(["exact", "rk2", "euler"])),
        speed_applies_to=draw(st.sampled_from(["previous_interval", "next_interval"])),
        wheel_angle_wrap=wrap,
        velocity_rolling_window_size=draw(st.integers(1, 10)),
        initial_x=draw(st.floats(-5, 5)),
        initial_y=draw(st.floats(-5, 5)),
        initial_yaw=draw(st.floats(-3, 3)),
        max_gap=0.5,
        kr=1e-3,
        kl=2e-3,
        time_offset=draw(st.sampled_from([0.0, 0.18, -0.5])),
        linear_scale=draw(st.sampled_from([1.0, 0.96])),
        angular_bias=draw(st.sampled_from([0.0, 0.01])),
    )
    kin = KinematicsParameters(
        encoder_counter_bits=bits, right_wheel_radius_multiplier=1.01, ticks_per_revolution=tpr
    )
    return WheelLog(kind, t, right, left), local, kin


@settings(max_examples=examples(300))  # all 300 under --hypothesis-profile=full
@given(case=logs())
def test_batch_engine_equals_per_sample_engine(case):
    log, local, kin = case
    one = replay(log, local, kin, engine="per-sample")
    batch = replay(log, local, kin, engine="batch")
    assert len(batch) == len(one)
    assert np.array_equal(batch.status, one.status)
    assert +batch.counters == +one.counters  # every counter (zero entries dropped)
    for column in ("t", "x", "y", "v", "w"):
        assert np.allclose(getattr(batch, column), getattr(one, column), rtol=0, atol=1e-9), column
    d = np.remainder(batch.theta - one.theta + math.pi, 2 * math.pi) - math.pi
    assert np.abs(d).max(initial=0.0) < 1e-9
    assert np.allclose(batch.cov, one.cov, rtol=1e-6, atol=1e-12)


def test_one_tick_across_the_63_bit_wrap_is_one_tick_in_both_engines():
    """The old batch engine's modulo overflowed int64 at 63 bits: x = -1.8e15 m."""
    top = (1 << 62) - 1
    log = WheelLog(
        "ticks",
        np.array([0.0, 0.01]),
        np.array([top, -(1 << 62)], dtype=np.int64),
        np.array([top, -(1 << 62)], dtype=np.int64),
    )
    kin = KinematicsParameters(encoder_counter_bits=63)
    for engine in ("per-sample", "batch"):
        traj = replay(log, kinematics=kin, engine=engine)
        assert traj.x[-1] == np.float64(0.05 * 2 * math.pi / 1632), engine


def test_a_log_left_with_one_sample_is_its_reference_in_both_engines():
    """A non-finite stamp can leave one sample: the batch engine's interval check has none."""
    log = WheelLog("speeds", np.array([100.0, math.nan]), np.zeros(2), np.zeros(2))
    for engine in ("per-sample", "batch"):
        traj = replay(log, engine=engine)
        assert len(traj) == 1 and traj.status[0] == 0 and traj.counters["rejected"] == 1, engine


def test_an_implausible_wheel_speed_is_refused_by_the_batch_engine_itself(monkeypatch):
    """One spike in a long speed log used to send the whole log to the per-sample engine
    (about 1,000 times slower); it is refused before its stamp is looked at, as live."""
    import odos.odometry.batch as batch

    t = 100.0 + 0.01 * np.arange(2000)
    right, left = np.full(2000, 5.0), np.full(2000, 4.0)
    right[700] = 1e4  # no motor turns a wheel at 10,000 rad/s
    left[1500] = -1e4
    log = WheelLog("speeds", t, right, left)
    one = replay(log, engine="per-sample")

    def no_fallback(*args, **kwargs):
        raise AssertionError("the batch engine fell back to the per-sample one")

    monkeypatch.setattr(batch, "integrate_samples", no_fallback)
    two = replay(log, engine="batch")
    assert one.counters["rejected"] == two.counters["rejected"] == 2
    assert len(two) == len(one) == 1998
    assert np.allclose(two.x, one.x, rtol=0, atol=1e-9) and np.allclose(two.y, one.y, atol=1e-9)
    assert np.allclose(two.cov, one.cov, rtol=1e-6, atol=1e-12)
