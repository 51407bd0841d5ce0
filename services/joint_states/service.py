"""joint_states: the wheels' sensor_msgs/JointState on ``{ns}/joint_states``, measured from
``{ns}/wheels`` when the encoders report positions, else integrated from ``{ns}/odom``."""

from __future__ import annotations

import time

from odos.runtime import Node, service_main
from odos.tf import parse_urdf, read_robot_description
from schemas import JointState, Odometry, WheelEncoders

from .core import WheelJoints


def setup(node: Node):
    joints = WheelJoints(
        node.settings, parse_urdf(read_robot_description(node.settings.robot_description))
    )
    pub = node.publisher(node.keys.joint_states, JointState, ros2_topic="joint_states")

    # with the receipt time: the one time policy checks each stream's stamps against it
    on_odom = node.relay(
        node.keys.odom,
        lambda msg: joints.from_odometry(msg, time.time()),
        pub.put,
        (ValueError,),
        joints.warnings,
    )
    on_wheels = node.relay(
        node.keys.wheels,
        lambda msg: joints.from_wheels(msg, time.time()),
        pub.put,
        (ValueError,),
        joints.warnings,
    )
    node.subscribe(node.keys.wheels, WheelEncoders, on_wheels)
    node.subscribe(node.keys.odom, Odometry, on_odom)
    return None


def main(argv=None) -> int:
    return service_main(
        "joint_states",
        ["kinematics", "localisation", "joint_states", "ros2"],  # localisation: its wheel rules
        "Publish the wheel joint states: measured encoder positions, or integrated odometry.",
        "python -m services.joint_states -e tcp/127.0.0.1:7447",
        setup,
        argv,
    )
