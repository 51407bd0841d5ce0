"""tf_tree as robot_state_publisher, its lookup queryable, and the tf / nodes CLI (issue 4)."""

import math
from contextlib import nullcontext

import pytest

from odos.config import load_config
from odos.tf import (
    NANOSECONDS_PER_SECOND,
    InvalidTransformError,
    TfBuffer,
    check_tree,
    quaternion_from_rpy,
)
from schemas import Header, JointState, Odometry, Pose, PoseWithCovariance, Quaternion, Time
from services.tf_tree.core import JointStateError, StampError, TfTree

IDENTITY_Q = (0.0, 0.0, 0.0, 1.0)


def tree(**env) -> TfTree:
    return TfTree(load_config(env=env).settings)


def test_statics_are_one_merged_message_with_map_to_odom_from_the_parameters():
    t = tree(ODOS_TF_TREE_MAP_TO_ODOM="1,2,0,0,0,1.5")
    msg = t.static_message(Time(sec=1))
    by_child = {ts.child_frame_id: ts for ts in msg.transforms}
    m2o = by_child["odom"]
    assert m2o.header.frame_id == "map"
    assert (m2o.transform.translation.x, m2o.transform.translation.y) == (1.0, 2.0)
    q = quaternion_from_rpy(0, 0, 1.5)
    assert m2o.transform.rotation.z == pytest.approx(q[2])
    assert len(msg.transforms) == 8  # map->odom and seven fixed joints of the URDF


def test_joint_state_with_mismatched_lengths_is_rejected():
    t = tree()
    with pytest.raises(JointStateError, match="2 names but 1 positions"):
        t.from_joint_state(
            JointState(name=["wheel_right_joint", "wheel_left_joint"], position=[0.0])
        )


def test_moving_joints_are_stamped_with_the_joint_state_and_unknown_ones_ignored():
    t = tree()
    out = t.from_joint_state(
        JointState(
            header=Header(stamp=Time(sec=7, nanosec=5)),
            name=["wheel_left_joint", "not_a_joint"],
            position=[math.pi, 1.0],
        )
    )
    assert [ts.child_frame_id for ts in out.transforms] == ["wheel_left_link"]
    ts = out.transforms[0]
    assert ts.header.stamp == Time(sec=7, nanosec=5) and ts.header.frame_id == "base_link"
    assert abs(ts.transform.rotation.y) == pytest.approx(1.0)  # pi about +y


def _odom(sec: float, w: float = 1.0) -> Odometry:
    return Odometry(
        header=Header(stamp=Time.from_sec(sec), frame_id="odom"),
        child_frame_id="base_footprint",
        pose=PoseWithCovariance(pose=Pose(orientation=Quaternion(w=w))),
    )


def test_one_old_message_is_refused_and_never_clears_the_buffer():
    """Issue 19, point 6: tf2 clears on a jump of the clock it runs on, not on a message."""
    t = tree()
    t.static_message(Time(sec=1))
    for k in range(20):
        t.from_odometry(_odom(10 + k * 0.1))
    for stamp in (3.0, 11.0, 11.9):  # replayed old, a step back, a duplicate
        with pytest.raises(StampError):
            t.from_odometry(_odom(stamp))
    assert t.buffer.edge_info("base_footprint")["samples"] == 20  # nothing cleared
    t.from_odometry(_odom(12.0))
    assert t.buffer.edge_info("base_footprint")["samples"] == 21


@pytest.mark.parametrize("ahead", [0.07, 0.04])
def test_one_odom_stamped_ahead_never_clears_the_odom_history(ahead):
    """Live odom at 100 Hz, one message stamped ahead: beyond the time policy's margin it is
    refused; within it the genuine ones behind it are refused until they pass it. Either way
    no resync and nothing cleared (an outside tester's: +0.07 s made tf_tree resynchronise and
    clear its odom transforms, and lookups 0.1-0.5 s back failed)."""
    t = tree()
    t.static_message(Time(sec=1))
    for k in range(100):
        t.from_odometry(_odom(100 + k * 0.01), received=100 + k * 0.01)
    with pytest.raises(StampError) if ahead > 0.05 else nullcontext():
        t.from_odometry(_odom(101 + ahead), received=101.0)
    for k in range(101, 200):
        try:
            t.from_odometry(_odom(100 + k * 0.01), received=100 + k * 0.01)
        except StampError:
            assert k <= 104, k  # behind a stray within the margin: out of order
    assert not any("restarted" in w for w in t.warnings), t.warnings
    assert t.buffer.edge_info("base_footprint")["samples"] >= 195


def test_a_restarted_source_resynchronises_after_resync_samples_and_clears_only_its_own():
    t = tree()
    t.static_message(Time(sec=1))
    for k in range(20):
        t.from_odometry(_odom(100 + k * 0.1))
    t.from_joint_state(JointState(header=Header(stamp=Time(sec=100)), name=[], position=[]))
    n = t.clocks["odom"].resync_samples
    for k in range(n - 1):  # a restarted localisation: its stamps start again near 0
        with pytest.raises(StampError):
            t.from_odometry(_odom(1 + k * 0.1))
    t.from_odometry(_odom(1 + (n - 1) * 0.1))  # n in a row that agree: the new clock
    assert t.buffer.edge_info("base_footprint")["samples"] == 1
    assert "base_link" in t.buffer.frames()  # statics stay
    assert any("odom restarted" in w for w in t.warnings)


def test_the_clock_tf_tree_runs_on_jumping_back_clears_the_dynamic_buffer():
    t = tree()
    t.static_message(Time(sec=1))
    t.clock_now(1000.0)
    for k in range(5):
        t.from_odometry(_odom(10 + k * 0.1))
    t.clock_now(1000.5)
    assert t.buffer.edge_info("base_footprint")["samples"] == 5
    t.clock_now(900.0)  # the system clock stepped back
    assert "base_footprint" not in t.buffer.frames() and "base_link" in t.buffer.frames()
    t.from_odometry(_odom(3.0))  # and the inputs' clocks start afresh
    assert t.buffer.edge_info("base_footprint")["samples"] == 1


def test_a_quaternion_that_is_not_unit_is_refused_under_its_reason_and_changes_nothing():
    t = tree()
    t.from_odometry(_odom(10.0))
    with pytest.raises(InvalidTransformError, match="^quaternion not normalised: "):
        t.from_odometry(_odom(10.1, w=2.0))
    assert t.buffer.edge_info("base_footprint")["samples"] == 1
    t.from_odometry(_odom(10.1))  # its stamp was not taken either
    assert t.buffer.edge_info("base_footprint")["samples"] == 2


def test_namespace_prefixes_every_robot_frame_but_not_map():
    t = tree(ODOS_NS="robot1")
    frames = {(ts.header.frame_id, ts.child_frame_id) for ts in t.static_message(Time()).transforms}
    assert ("map", "robot1/odom") in frames
    assert ("robot1/base_footprint", "robot1/base_link") in frames


def test_rep105_check_explains_what_is_wrong():
    b = TfBuffer()
    b.set_transform("odom", "base_footprint", NANOSECONDS_PER_SECOND, (0, 0, 0), IDENTITY_Q)
    b.set_transform("world", "camera_link_optical", 0, (0, 0, 0), IDENTITY_Q, static=True)
    problems = check_tree(b, conflicting_parents={"base_footprint": {"odom", "map"}})
    text = "\n".join(problems)
    assert "'base_footprint' has 2 parents" in text
    assert "2 roots (odom, world)" in text
    assert "'odom' has no parent: REP-105 wants map -> odom" in text
    assert "camera_link_optical: an _optical frame should have z forward" in text
    good = TfBuffer()
    good.set_transform("map", "odom", 0, (0, 0, 0), IDENTITY_Q, static=True)
    good.set_transform("odom", "base_footprint", NANOSECONDS_PER_SECOND, (0, 0, 0), IDENTITY_Q)
    assert check_tree(good) == []


def test_joint_states_refuse_a_twist_no_wheel_can_turn_and_prefer_measured_positions():
    from odos.tf import parse_urdf, read_robot_description
    from schemas import Twist, TwistWithCovariance, Vector3, WheelEncoders
    from services.joint_states.core import WheelJoints

    settings = load_config(env={}).settings
    joints = WheelJoints(settings, parse_urdf(read_robot_description("")))
    fast = Odometry(
        header=Header(stamp=Time(sec=1)),
        twist=TwistWithCovariance(twist=Twist(linear=Vector3(x=1.7e308))),
    )
    with pytest.raises(ValueError, match="implausible twist: right wheel"):
        joints.from_odometry(fast)
    first = joints.from_wheels(
        WheelEncoders(header=Header(stamp=Time(sec=2)), right_ticks=1632, left_ticks=-1632)
    )
    assert first.position == pytest.approx([2 * math.pi, -2 * math.pi])
    second = joints.from_wheels(
        WheelEncoders(
            header=Header(stamp=Time(sec=2, nanosec=10**7)), right_ticks=1632 + 16, left_ticks=-1632
        )
    )
    assert second.velocity == pytest.approx([16 * 2 * math.pi / 1632 / 0.01, 0.0])
    assert joints.from_odometry(fast) is None  # measured positions win from now on


def test_joint_states_share_localisations_wheel_position_rules():
    """One wheel-position class (issue 19, point 6): joint_states' wheel angles are
    localisation's WheelOdometry's, so a spike, a replayed old sample and a counter reset are
    handled the same way (refused; a run of them resynchronises without a jump)."""
    from odos.odometry import WheelOdometry
    from odos.tf import parse_urdf, read_robot_description
    from schemas import WheelEncoders
    from services.joint_states.core import WheelJoints

    settings = load_config(env={}).settings
    joints = WheelJoints(settings, parse_urdf(read_robot_description("")))
    odo = WheelOdometry(settings.localisation, settings.kinematics)
    per_tick = 2 * math.pi / settings.kinematics.ticks_per_revolution

    def sample(t, r, l_):
        return WheelEncoders(header=Header(stamp=Time.from_sec(t)), right_ticks=r, left_ticks=l_)

    stream = [(1.0 + k * 0.01, 5000 + 10 * k, 7000 + 10 * k) for k in range(10)]
    stream += [(1.1, 10**6, 0), (0.5, 5000, 7000)]  # a spike, a replayed old sample
    stream += [(1.1 + k * 0.01, 10 * k, 10 * k) for k in range(8)]  # the counters restarted
    refused = 0
    for t, r, l_ in stream:
        u = odo.update_ticks(t, r, l_)
        try:
            js = joints.from_wheels(sample(t, r, l_))
        except ValueError:
            refused += 1
            continue
        assert u.status.value != "rejected"
        assert js.position == pytest.approx(
            [5000 * per_tick + odo.wheel_angles[0], 7000 * per_tick + odo.wheel_angles[1]]
        )
    assert refused == odo.counters["rejected"] >= 2
    # no jump: 9 steps of 10 ticks before, the restarted run's motion after its first sample
    assert js.position[0] == pytest.approx((5000 + 90 + 70) * per_tick)


def test_odom_on_a_clock_stepped_back_onto_old_stamps_is_new_not_sent_again():
    """The robot's clock steps back 0.5 s onto stamps odom already had, with new poses: that is
    a new clock (a resync after resync_samples), not 50 samples sent again (an outside
    tester's: with the stamp alone judged, 50 were refused as re-sent). The same message sent
    again is."""
    t = tree()
    t.static_message(Time(sec=1))

    def odom(stamp: float, x: float) -> Odometry:
        msg = _odom(stamp)
        msg.pose.pose.position.x = x
        return msg

    for k in range(100):
        t.from_odometry(odom(100 + k * 0.01, 0.001 * k), received=100 + k * 0.01)
    with pytest.raises(StampError, match="sent again"):
        t.from_odometry(odom(100.99, 0.099), received=101.0)
    refused = 0
    for k in range(100, 160):  # stamps 0.5 s back: 100.50, 100.51, ... as before, new poses
        try:
            t.from_odometry(odom(100 + k * 0.01 - 0.5, 0.001 * k), received=100 + k * 0.01)
        except StampError:
            refused += 1
    assert refused == t.clocks["odom"].resync_samples - 1
