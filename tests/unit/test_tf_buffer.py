"""The TF buffer against tf2's own cases, interpolation, URDF and a chain through a wheel."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from odos.tf import (
    NANOSECONDS_PER_SECOND,
    ConnectivityException,
    ExtrapolationException,
    InvalidTransformError,
    LookupException,
    LoopError,
    RigidTransform,
    TfBuffer,
    parse_urdf,
    quaternion_from_rpy,
    quaternion_from_yaw,
    read_robot_description,
    rpy_from_quaternion,
    slerp,
)

IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)


def test_lookup_in_an_empty_buffer_is_a_lookup_exception():
    with pytest.raises(LookupException, match="does not exist"):
        TfBuffer().lookup_transform("a", "b", 0)


def test_one_sample_found_at_its_time_not_later():
    b = TfBuffer()
    b.set_transform("foo", "bar", 2 * NANOSECONDS_PER_SECOND, (1, 0, 0), IDENTITY_Q)
    tf, t = b.lookup_transform("foo", "bar", 2 * NANOSECONDS_PER_SECOND)
    assert tf.translation[0] == 1 and t == 2 * NANOSECONDS_PER_SECOND
    with pytest.raises(ExtrapolationException, match="into the future: only one sample"):
        b.lookup_transform("foo", "bar", 4 * NANOSECONDS_PER_SECOND)
    with pytest.raises(ExtrapolationException, match="into the past: only one sample"):
        b.lookup_transform("foo", "bar", 1 * NANOSECONDS_PER_SECOND)
    b.set_transform("foo", "bar", 3 * NANOSECONDS_PER_SECOND, (2, 0, 0), IDENTITY_Q)
    with pytest.raises(ExtrapolationException, match="into the past"):
        b.lookup_transform("foo", "bar", 1 * NANOSECONDS_PER_SECOND)
    with pytest.raises(ExtrapolationException, match="into the future"):
        b.lookup_transform("foo", "bar", 4 * NANOSECONDS_PER_SECOND)
    tf, _ = b.lookup_transform("foo", "bar", int(2.5 * NANOSECONDS_PER_SECOND))
    assert tf.translation[0] == pytest.approx(1.5)


def test_static_transform_is_valid_at_every_time():
    b = TfBuffer()
    b.set_transform("foo", "bar", 1 * NANOSECONDS_PER_SECOND, (0, 0, 1), IDENTITY_Q, static=True)
    for t in (0, 2 * NANOSECONDS_PER_SECOND, 10**6 * NANOSECONDS_PER_SECOND):
        assert b.lookup_transform("foo", "bar", t)[0].translation[2] == 1


def test_midway_interpolation_lerps_translation_and_slerps_rotation():
    b = TfBuffer()
    b.set_transform(
        "odom", "base", 10 * NANOSECONDS_PER_SECOND, (0, 0, 0), quaternion_from_yaw(0.0)
    )
    b.set_transform(
        "odom", "base", 11 * NANOSECONDS_PER_SECOND, (2, 4, 0), quaternion_from_yaw(math.pi / 2)
    )
    tf, _ = b.lookup_transform("odom", "base", int(10.5 * NANOSECONDS_PER_SECOND))
    assert tf.translation == pytest.approx([1, 2, 0])
    assert rpy_from_quaternion(tf.rotation)[2] == pytest.approx(math.pi / 4)
    tf, _ = b.lookup_transform("odom", "base", int(10.25 * NANOSECONDS_PER_SECOND))
    assert rpy_from_quaternion(tf.rotation)[2] == pytest.approx(math.pi / 8)


def test_identity_connectivity_and_time_zero():
    b = TfBuffer()
    b.set_transform("map", "odom", 0, (1, 0, 0), IDENTITY_Q, static=True)
    b.set_transform("odom", "base", 1 * NANOSECONDS_PER_SECOND, (0, 1, 0), IDENTITY_Q)
    b.set_transform("odom", "base", 3 * NANOSECONDS_PER_SECOND, (0, 3, 0), IDENTITY_Q)
    b.set_transform(
        "other_root", "x", 1 * NANOSECONDS_PER_SECOND, (0, 0, 0), IDENTITY_Q, static=True
    )
    tf, t = b.lookup_transform("base", "base", 0)
    assert np.allclose(tf.translation, 0) and tf.rotation[3] == 1
    tf, t = b.lookup_transform("map", "base", 0)  # time 0: the latest common time
    assert t == 3 * NANOSECONDS_PER_SECOND and tf.translation == pytest.approx([1, 3, 0])
    tf, _ = b.lookup_transform("base", "map", 2 * NANOSECONDS_PER_SECOND)  # inverse direction
    assert tf.translation == pytest.approx([-1, -2, 0])
    with pytest.raises(ConnectivityException, match="not part of the same tree"):
        b.lookup_transform("map", "x", 0)
    with pytest.raises(LookupException, match="nowhere"):
        b.lookup_transform("map", "nowhere", 0)


def test_the_cache_keeps_cache_time_behind_the_newest():
    b = TfBuffer(cache_time=10.0)
    for k in range(30):
        b.set_transform("odom", "base", k * NANOSECONDS_PER_SECOND, (k, 0, 0), IDENTITY_Q)
    info = b.edge_info("base")
    assert (
        info["oldest"] == 19 * NANOSECONDS_PER_SECOND
        and info["newest"] == 29 * NANOSECONDS_PER_SECOND
    )
    with pytest.raises(ExtrapolationException, match="past"):
        b.lookup_transform("odom", "base", 5 * NANOSECONDS_PER_SECOND)


@pytest.mark.parametrize(
    "parent,child,t,q,match",
    [
        ("a", "a", (0, 0, 0), IDENTITY_Q, "both 'a'"),
        ("", "b", (0, 0, 0), IDENTITY_Q, "empty frame id"),
        ("a", "b", (math.nan, 0, 0), IDENTITY_Q, "NaN"),
        ("a", "b", (0, 0, 0), (0, 0, 0, 1.02), "not normalised"),
    ],
)
def test_invalid_transforms_are_refused(parent, child, t, q, match):
    with pytest.raises(InvalidTransformError, match=match):
        TfBuffer().set_transform(parent, child, 0, t, q)


def test_a_loop_is_reported():
    b = TfBuffer()
    b.set_transform("a", "b", 0, (0, 0, 0), IDENTITY_Q, static=True)
    b.set_transform("b", "c", 0, (0, 0, 0), IDENTITY_Q, static=True)
    b.set_transform("c", "a", 0, (0, 0, 0), IDENTITY_Q, static=True)
    with pytest.raises(LoopError, match="loop"):
        b.lookup_transform("a", "c", 0)


@given(
    st.floats(-3, 3),
    st.floats(-1.5, 1.5),
    st.floats(-3, 3),
    st.lists(st.floats(-5, 5), min_size=3, max_size=3),
)
def test_transform_inverse_and_rpy_round_trip(roll, pitch, yaw, xyz):
    tf = RigidTransform.from_xyz_rpy(xyz, (roll, pitch, yaw))
    ident = tf @ tf.inverse()
    assert np.allclose(ident.translation, 0, atol=1e-12)
    assert abs(abs(ident.rotation[3]) - 1) < 1e-12
    q = quaternion_from_rpy(*rpy_from_quaternion(tf.rotation))
    assert min(np.abs(q - tf.rotation).max(), np.abs(q + tf.rotation).max()) < 1e-9


def test_slerp_ends_and_shortest_arc():
    a, b = quaternion_from_yaw(0.1), quaternion_from_yaw(0.5)
    assert np.allclose(slerp(a, b, 0), a) and np.allclose(slerp(a, b, 1), b)
    assert rpy_from_quaternion(slerp(a, -b, 0.5))[2] == pytest.approx(0.3)


def test_urdf_parses_with_defaults_and_rep103_frames():
    model = parse_urdf(read_robot_description())
    assert model.root == "base_footprint"
    j = model.joints
    assert j["base_link_joint"].origin.translation == pytest.approx([0, 0, 0.05])
    assert j["chassis_joint"].origin.translation == pytest.approx([0, 0, 0])  # no <origin>
    assert j["wheel_right_joint"].type == "continuous"
    assert j["wheel_right_joint"].axis == pytest.approx([0, 1, 0])
    assert j["caster_joint"].origin.translation == pytest.approx([-0.095, 0, -0.03])
    opt = j["camera_optical_joint"].origin
    assert opt.apply([0, 0, 1]) == pytest.approx([1, 0, 0], abs=1e-12)  # z forward
    assert opt.apply([1, 0, 0]) == pytest.approx([0, -1, 0], abs=1e-12)  # x right
    assert opt.apply([0, 1, 0]) == pytest.approx([0, 0, -1], abs=1e-12)  # y down
    custom = parse_urdf(
        '<robot name="r"><link name="a"/><link name="b"/>'
        '<joint name="j" type="revolute"><parent link="a"/><child link="b"/>'
        '<limit lower="-1" upper="1" effort="1" velocity="1"/></joint></robot>'
    )
    assert custom.joints["j"].axis == pytest.approx([1, 0, 0])  # URDF's default axis


def test_a_chain_through_a_wheel_joint_matches_hand_computed_values():
    """map -> odom -> base_footprint -> base_link -> wheel_right_link with the wheel turned by
    pi/2: a point 0.05 m ahead of the wheel centre (+x of the wheel link) ends up below it."""
    model = parse_urdf(read_robot_description())
    b = TfBuffer()
    b.set_transform(
        "map", "odom", 0, (1.0, 2.0, 0.0), quaternion_from_yaw(math.pi / 2), static=True
    )
    b.set_transform(
        "odom",
        "base_footprint",
        5 * NANOSECONDS_PER_SECOND,
        (0.5, 0.0, 0.0),
        quaternion_from_yaw(0.0),
    )
    for jn in ("base_link_joint",):
        jt = model.joints[jn].transform()
        b.set_transform("base_footprint", "base_link", 0, jt.translation, jt.rotation, static=True)
    wheel = model.joints["wheel_right_joint"].transform(math.pi / 2)
    b.set_transform(
        "base_link",
        "wheel_right_link",
        5 * NANOSECONDS_PER_SECOND,
        wheel.translation,
        wheel.rotation,
    )
    tf, _ = b.lookup_transform("map", "wheel_right_link", 5 * NANOSECONDS_PER_SECOND)
    # wheel centre in base_footprint: (0.052, -0.095, 0.0475); odom: +0.5 in x;
    # map: rotate by +90 deg about z then add (1, 2, 0)
    cx, cy, cz = 0.552, -0.095, 0.0475
    assert tf.apply([0, 0, 0]) == pytest.approx([1.0 - cy, 2.0 + cx, cz], abs=1e-12)
    # rotation about +y by +90 deg maps +x to -z
    assert tf.apply([0.05, 0, 0]) == pytest.approx([1.0 - cy, 2.0 + cx, cz - 0.05], abs=1e-12)


@given(
    yaw=st.floats(-3.1, 3.1),
    roll=st.floats(-0.3, 0.3),
    scale=st.floats(0.5, 2.0),
)
def test_yaw_of_a_quaternion_does_not_depend_on_its_length(yaw, roll, scale):
    """As tf2's getYaw: a TUM pose whose quaternion is 0.4 % long (within what readers accept
    as unit) read 0.25 degrees off, so odos eval of a file against itself scaled by 1.004 gave
    a heading error (an outside tester's)."""
    from odos.geometry.transforms import (
        quaternion_from_axis_angle,
        quaternion_multiply,
        rpy_from_quaternion,
        yaw_from_quaternion,
    )

    q = quaternion_multiply(
        quaternion_from_axis_angle((0, 0, 1), yaw), quaternion_from_axis_angle((1, 0, 0), roll)
    )
    x, y, z, w = (scale * v for v in q)
    assert yaw_from_quaternion(float(x), float(y), float(z), float(w)) == pytest.approx(
        yaw, abs=1e-9
    )
    got = yaw_from_quaternion(np.array([x]), np.array([y]), np.array([z]), np.array([w]))
    assert got[0] == pytest.approx(yaw, abs=1e-9)
    assert rpy_from_quaternion((x, y, z, w))[:2] == pytest.approx((roll, 0.0), abs=1e-9)


def test_the_angles_of_a_zero_quaternion_are_zero_not_a_division_by_zero():
    """A reviewer's: the length-free pitch divided by the squared length."""
    from odos.geometry.transforms import rpy_from_quaternion, yaw_from_quaternion

    assert rpy_from_quaternion((0.0, 0.0, 0.0, 0.0)) == (0.0, 0.0, 0.0)
    assert yaw_from_quaternion(0.0, 0.0, 0.0, 0.0) == 0.0
