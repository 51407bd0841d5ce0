"""Which ROS 2 topics odos speaks, their names, types and QoS, and the rule that keeps the
bridge's keys out of odos's own key space.

odos owns ``{ns}/**`` (its native MessagePack keys, a published contract) and ``odos/**``. A
zenoh-bridge-ros2dds maps a ROS topic to its name under the bridge's ``namespace``; if that lands
in odos's space, the bridge would forward MessagePack into DDS and odos would receive CDR on its
own subscribers. Such a configuration is refused with the fix named.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from ..errors import ConfigError
from .parameters import Ros2Parameters
from .wire import RELIABLE_10, SENSOR_DATA, TRANSIENT_LOCAL_1, QosProfile, bridge_key, join_name


@dataclass(frozen=True)
class RosTopic:
    name: str  # fully qualified, e.g. /puzzlebot/odom
    ros_type: str
    qos: QosProfile


def output_namespace(p: Ros2Parameters, ns: str) -> str:
    """The ROS namespace of odos's outputs (see ``ros2.namespace``)."""
    if p.namespace != "auto":
        return p.namespace
    return f"/{ns}" if p.format == "rmw_zenoh" else "/"


class DomainIdError(ConfigError, ValueError):
    """ROS_DOMAIN_ID set to something that is not a domain."""


def domain_id(p: Ros2Parameters, env=None) -> int:
    """``ros2.domain_id``, or ROS_DOMAIN_ID when it is -1, else 0 (ROS 2's rule)."""
    if p.domain_id >= 0:
        return p.domain_id
    text = (os.environ if env is None else env).get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    if not text.isdigit() or int(text) > 232:
        raise DomainIdError(f"ROS_DOMAIN_ID: {text!r} is not a domain id (0..232)")
    return int(text)


@dataclass(frozen=True)
class Ros2Topics:
    odom: RosTopic
    tf: RosTopic
    tf_static: RosTopic
    joint_states: RosTopic
    cmd_vel: RosTopic
    right_wheel: RosTopic
    left_wheel: RosTopic
    imu: RosTopic

    def all(self) -> list[RosTopic]:
        return [
            self.odom,
            self.tf,
            self.tf_static,
            self.joint_states,
            self.cmd_vel,
            self.right_wheel,
            self.left_wheel,
            self.imu,
        ]


def ros2_topics(p: Ros2Parameters, ns: str) -> Ros2Topics:
    out = output_namespace(p, ns)
    return Ros2Topics(
        odom=RosTopic(join_name(out, "odom"), "nav_msgs/msg/Odometry", RELIABLE_10),
        tf=RosTopic(join_name(out, "tf"), "tf2_msgs/msg/TFMessage", RELIABLE_10),
        tf_static=RosTopic(
            join_name(out, "tf_static"), "tf2_msgs/msg/TFMessage", TRANSIENT_LOCAL_1
        ),
        joint_states=RosTopic(
            join_name(out, "joint_states"), "sensor_msgs/msg/JointState", RELIABLE_10
        ),
        cmd_vel=RosTopic(p.cmd_vel_topic, "geometry_msgs/msg/Twist", RELIABLE_10),
        right_wheel=RosTopic(p.right_wheel_topic, "std_msgs/msg/Float32", SENSOR_DATA),
        left_wheel=RosTopic(p.left_wheel_topic, "std_msgs/msg/Float32", SENSOR_DATA),
        imu=RosTopic(p.imu_topic, "sensor_msgs/msg/Imu", SENSOR_DATA),
    )


def check_bridge_keys(p: Ros2Parameters, namespaces: list[str]) -> None:
    """Raise ValueError (naming the key and the fix) if, in the bridge format, a ROS topic of any
    robot would map into odos's own key space."""
    if p.format != "bridge":
        return
    for ns in namespaces:
        for topic in ros2_topics(p, ns).all():
            key = bridge_key(p.bridge_namespace, topic.name)
            owner = next(
                (space for space in (ns, "odos") if key == space or key.startswith(space + "/")),
                None,
            )
            if owner is None:
                continue
            where = (
                f"bridge namespace {p.bridge_namespace!r}"
                if p.bridge_namespace
                else "a bridge with no namespace"
            )
            raise ValueError(
                f"ros2.bridge_namespace: through {where}, the ROS topic {topic.name} is the Zenoh "
                f"key {key!r}, inside odos's own keys {owner}/**; set ros2.bridge_namespace = "
                f"'ros2' (and the bridge's namespace: \"/ros2\"), or leave ros2.namespace 'auto' "
                f"(outputs on /odom, /tf, ... through a bridge)"
            )
