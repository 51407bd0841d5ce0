"""The ROS 2 interop parameters, declared once (TOML section ``ros2``)."""

from __future__ import annotations

from typing import Annotated, Literal

from ..odometry.parameters import Section, described

#: A fully qualified ROS name: /a/b_c (each token starts with a letter or '_')
ROS_NAME_PATTERN = r"^(/[A-Za-z_][A-Za-z0-9_]*)+$"


class Ros2Parameters(Section):
    format: Annotated[
        Literal["off", "rmw_zenoh", "bridge"],
        described(
            "ROS 2 on the wire: off; rmw_zenoh (ROS nodes with RMW_IMPLEMENTATION=rmw_zenoh_cpp); "
            "bridge (a zenoh-bridge-ros2dds in front of DDS / micro-ROS)"
        ),
    ] = "off"
    domain_id: Annotated[
        int, described("ROS domain of the rmw_zenoh keys; -1: ROS_DOMAIN_ID, else 0", ge=-1, le=232)
    ] = -1
    namespace: Annotated[
        str,
        described(
            "ROS namespace of odos's outputs (odom, tf, tf_static, joint_states); 'auto': "
            "'/<ns>' with rmw_zenoh, '/' (the standard /odom, /tf) through a bridge",
            pattern=r"^(auto|/|(/[A-Za-z_][A-Za-z0-9_]*)+)$",
        ),
    ] = "auto"
    bridge_namespace: Annotated[
        str,
        described(
            "the zenoh-bridge-ros2dds `namespace` odos talks through, without slashes at the ends; "
            "empty: the bridge's default (none)",
            pattern=r"^([A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*)?$",
        ),
    ] = ""
    right_wheel_topic: Annotated[
        str,
        described(
            "std_msgs/Float32 right wheel speed, rad/s (the Puzzlebot firmware's name)",
            pattern=ROS_NAME_PATTERN,
        ),
    ] = "/VelocityEncR"
    left_wheel_topic: Annotated[
        str, described("std_msgs/Float32 left wheel speed, rad/s", pattern=ROS_NAME_PATTERN)
    ] = "/VelocityEncL"
    imu_topic: Annotated[
        str,
        described(
            "sensor_msgs/Imu of the robot, bridged onto {ns}/imu for localisation.imu_fusion",
            pattern=ROS_NAME_PATTERN,
        ),
    ] = "/imu"
    cmd_vel_topic: Annotated[
        str, described("geometry_msgs/Twist velocity command", pattern=ROS_NAME_PATTERN)
    ] = "/cmd_vel"
    wheel_pair_window: Annotated[
        float,
        described(
            "right and left speeds stamped within this of each other are one sample, s",
            gt=0.0,
            le=1.0,
        ),
    ] = 0.005
