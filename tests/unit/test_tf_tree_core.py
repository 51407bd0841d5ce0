"""tf_tree as robot_state_publisher, its lookup queryable, and the tf / nodes CLI (issue 4)."""

import math

import pytest

from odos.config import load_config
from odos.tf import NANOSECONDS_PER_SECOND, TfBuffer, check_tree, quaternion_from_rpy
from schemas import Header, JointState, Odometry, Time
from services.tf_tree.core import JointStateError, TfTree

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


def test_time_moving_backwards_clears_the_dynamic_transforms():
    t = tree()
    t.static_message(Time(sec=1))
    for sec in (10, 11):
        t.from_odometry(
            Odometry(
                header=Header(stamp=Time(sec=sec), frame_id="odom"), child_frame_id="base_footprint"
            )
        )
    assert "base_footprint" in t.buffer.frames()
    t.from_odometry(
        Odometry(header=Header(stamp=Time(sec=3), frame_id="odom"), child_frame_id="base_footprint")
    )
    assert t.buffer.edge_info("base_footprint")["samples"] == 1  # history cleared
    assert "base_link" in t.buffer.frames()  # statics stay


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
