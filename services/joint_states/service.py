"""joint_states: ``{ns}/odom`` -> sensor_msgs/JointState of the wheels on ``{ns}/joint_states``."""

from __future__ import annotations

from schemas import JointState, Odometry

from odos.runtime import Node, service_main
from odos.tf import parse_urdf, read_robot_description
from .core import WheelJoints


def setup(node: Node):
    joints = WheelJoints(node.settings, parse_urdf(read_robot_description(
        node.settings.robot_description)))
    pub = node.publisher(node.keys.joint_states, JointState, ros2_topic="joint_states")

    on_odom = node.relay(node.keys.odom, joints.from_odometry, pub.put, (ValueError,),
                         joints.warnings)
    node.subscribe(node.keys.odom, Odometry, on_odom)
    return None


def main(argv=None) -> int:
    return service_main(
        "joint_states", ["kinematics", "joint_states", "ros2"],
        "Publish the wheel joint states derived from the odometry.",
        "python -m services.joint_states -e tcp/127.0.0.1:7447", setup, argv)
