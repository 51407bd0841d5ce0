"""Property tests of the integrators and the covariance (hypothesis)."""

import math

import numpy as np
import pytest
from conftest import examples
from hypothesis import given, settings
from hypothesis import strategies as st

from odos.odometry import LocalisationParameters, WheelOdometry, integrate_batch, pose_increment

angle = st.floats(-math.pi, math.pi)
small = st.floats(-2.0, 2.0)


@given(theta=angle, ds=st.floats(-1, 1), curvature=st.floats(-20, 20), steps=st.integers(1, 200))
def test_exact_method_follows_a_constant_curvature_arc_to_1e_12(theta, ds, curvature, steps):
    x = y = 0.0
    th = theta
    step = ds / steps
    for _ in range(steps):
        dx, dy = pose_increment(th, step, step * curvature, "exact")
        x, y, th = x + float(dx), y + float(dy), th + step * curvature
    k, s = curvature, ds
    if abs(k * s) < 1e-4:  # Taylor to k^2 (the closed form loses digits, denormals all of them)
        c, n = math.cos(theta), math.sin(theta)
        ax = s * c - k * s * s / 2 * n - k * k * s**3 / 6 * c
        ay = s * n + k * s * s / 2 * c - k * k * s**3 / 6 * n
    else:  # the analytic circle, (sin(theta+ks) - sin(theta))/k written without cancellation
        half = k * s / 2
        ax = 2 * math.cos(theta + half) * math.sin(half) / k
        ay = 2 * math.sin(theta + half) * math.sin(half) / k
    assert math.hypot(x - ax, y - ay) < 1e-12


@given(theta=angle, ds=st.floats(-1, 1), dtheta=st.floats(-1e-2, 1e-2))
def test_exact_method_is_smooth_through_zero_turn(theta, ds, dtheta):
    """No branch: the step differs from the straight step by O(ds * dtheta), continuously."""
    dx, dy = pose_increment(theta, ds, dtheta, "exact")
    sx, sy = pose_increment(theta, ds, 0.0, "exact")
    assert math.hypot(dx - sx, dy - sy) <= abs(ds) * abs(dtheta) * 0.5 + 1e-15


@pytest.mark.parametrize("u", [1e-3 * (1 - 1e-9), 1e-3 * (1 + 1e-9), 1e-5, 0.5e-3])
def test_sinc_series_and_closed_form_agree_at_the_switch(u):
    """Where the series takes over, it equals sin(u)/u and its derivative to rounding."""
    from odos.odometry.integration import _sinc_and_derivative

    s, d = _sinc_and_derivative(u)
    assert abs(s - math.sin(u) / u) < 2e-16
    # the closed form cancels (its own error is about 1e-16 / u), so compare loosely
    assert abs(d - (u * math.cos(u) - math.sin(u)) / (u * u)) < 1e-10
    assert d == pytest.approx(-u / 3, rel=1e-6)


@given(theta=angle, ds=small, dtheta=small)
def test_methods_agree_on_chord_length_and_direction(theta, ds, dtheta):
    ex = pose_increment(theta, ds, dtheta, "exact")
    rk = pose_increment(theta, ds, dtheta, "rk2")
    # rk2 points along the chord but with the arc's length; exact has the chord's length
    chord = abs(ds) * abs(math.sin(dtheta / 2) / (dtheta / 2)) if abs(dtheta) > 1e-9 else abs(ds)
    assert math.hypot(*ex) == pytest.approx(chord, abs=1e-12)
    assert math.hypot(*rk) == pytest.approx(abs(ds), abs=1e-12)
    assert ex[0] * rk[1] - ex[1] * rk[0] == pytest.approx(0.0, abs=1e-12)


@given(theta=angle, dphi_r=small, dphi_l=small)
def test_exact_motion_is_reversible(theta, dphi_r, dphi_l):
    o = WheelOdometry(LocalisationParameters(initial_x=0.3, initial_y=-0.2, initial_yaw=theta))
    o.update_angles(0.0, 0.0, 0.0)
    o.update_angles(0.1, dphi_r, dphi_l)
    o.update_angles(0.2, 0.0, 0.0)  # the same wheels turned back
    assert o.x == pytest.approx(0.3, abs=1e-12) and o.y == pytest.approx(-0.2, abs=1e-12)
    assert math.remainder(o.theta - theta, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)


@given(rot=angle, theta=angle, ds=small, dtheta=small)
def test_steps_are_rotation_invariant(rot, theta, ds, dtheta):
    for method in ("exact", "rk2", "euler"):
        a = np.array(pose_increment(theta, ds, dtheta, method))
        b = np.array(pose_increment(theta + rot, ds, dtheta, method))
        c, s = math.cos(rot), math.sin(rot)
        assert np.allclose([c * a[0] - s * a[1], s * a[0] + c * a[1]], b, atol=1e-12)


def test_rk2_and_euler_converge_to_exact_with_their_orders():
    """Integrating a fixed arc in n steps: euler's error falls as 1/n, rk2's as 1/n^2."""

    def end(method, n):
        x = y = th = 0.0
        for _ in range(n):
            dx, dy = pose_increment(th, 1.0 / n, 2.0 / n, method)
            x, y, th = x + float(dx), y + float(dy), th + 2.0 / n
        return np.array([x, y])

    truth = end("exact", 1)
    e = [np.linalg.norm(end("euler", n) - truth) for n in (10, 100)]
    r = [np.linalg.norm(end("rk2", n) - truth) for n in (10, 100)]
    assert 8 < e[0] / e[1] < 12
    assert 80 < r[0] / r[1] < 120


def path_covariance(rate_hz: float, seconds: float = 10.0):
    """A curving, accelerating path sampled at rate_hz; returns the final covariance and
    the distance travelled."""
    o = WheelOdometry(LocalisationParameters(kr=1e-3, kl=2e-3))
    n = int(round(seconds * rate_hz))
    t = np.arange(n + 1) / rate_hz

    def angles(tt):  # wheel angles (rad) as smooth functions of time
        return 8 * tt + 0.3 * np.sin(tt), 6 * tt - 0.2 * np.cos(0.7 * tt)

    for ti in t:
        o.update_angles(float(ti), *map(float, angles(ti)))
    return o.cov.copy(), o.distance


def test_covariance_of_a_path_does_not_depend_on_the_sample_rate():
    c10, _ = path_covariance(10)
    c100, _ = path_covariance(100)
    c1000, _ = path_covariance(1000)
    for c in (c10, c100):
        assert np.allclose(c, c1000, rtol=0.01, atol=1e-6 * np.abs(c1000).max())
    assert np.all(np.abs(c1000) > 0)  # every cross term is populated


def test_covariance_grows_with_distance_and_stays_a_covariance():
    o = WheelOdometry()
    o.update_angles(0.0, 0.0, 0.0)
    traces = []
    for k in range(1, 301):
        o.update_angles(k * 0.01, k * 0.1, k * 0.09)
        assert np.allclose(o.cov, o.cov.T)
        assert np.all(np.linalg.eigvalsh(o.cov) >= -1e-15)
        traces.append(np.trace(o.cov))
    assert all(b > a for a, b in zip(traces, traces[1:], strict=False))
    assert traces[-1] > 10 * traces[10]


finite_series = st.lists(
    st.tuples(st.floats(0.0005, 0.05), st.floats(-20, 20), st.floats(-20, 20)),
    min_size=2,
    max_size=300,
)


@settings(max_examples=examples(30), deadline=None)
@given(
    steps=finite_series,
    kind=st.sampled_from(["speeds", "angles", "ticks"]),
    applies=st.sampled_from(["previous_interval", "next_interval"]),
    chunk=st.integers(2, 40),
)
def test_chunked_batch_equals_one_piece(steps, kind, applies, chunk):
    """Long logs are integrated in chunks; the boundary must not show."""
    import odos.odometry.batch as batch_mod

    t = np.cumsum([s[0] for s in steps]) + 10.0
    a = np.array([s[1] for s in steps])
    b = np.array([s[2] for s in steps])
    if kind != "speeds":
        a, b = np.cumsum(a) * 0.01, np.cumsum(b) * 0.01
    if kind == "ticks":
        a, b = np.round(a * 100).astype(np.int64), np.round(b * 100).astype(np.int64)
    cfg = LocalisationParameters(
        speed_applies_to=applies, max_gap=0.03, initial_x=1.0, initial_y=-2.0, initial_yaw=0.3
    )
    whole = integrate_batch(t, a, b, kind, cfg)
    saved = batch_mod.CHUNK
    batch_mod.CHUNK = chunk
    try:
        parts = integrate_batch(t, a, b, kind, cfg)
    finally:
        batch_mod.CHUNK = saved
    assert len(parts) == len(whole)
    assert np.abs(parts.x - whole.x).max() < 1e-9 and np.abs(parts.y - whole.y).max() < 1e-9
    assert np.allclose(parts.cov, whole.cov, rtol=1e-6, atol=1e-12)
    assert np.array_equal(parts.status, whole.status)
    assert parts.counters == whole.counters
    # the heading and the twist too: a skipped gap's row holds the twist across a boundary
    d = np.remainder(parts.theta - whole.theta + np.pi, 2 * np.pi) - np.pi
    assert np.abs(d).max() < 1e-9
    assert np.allclose(parts.v, whole.v, rtol=0, atol=1e-9)
    assert np.allclose(parts.w, whole.w, rtol=0, atol=1e-9)
