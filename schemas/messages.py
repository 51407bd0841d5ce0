"""msgspec Structs that mirror ROS 2 messages by name and field.

Every Struct encodes as a MessagePack map keyed by the ROS field names, so any MessagePack decoder
can read the payloads (``header.frame_id``, ``pose.pose.position.x``, ...). Floats are constrained
to be finite: NaN and infinities are rejected at decode time, with the field's path in the error.
"""

from __future__ import annotations

import math
import time as _time
from typing import Annotated, Any, ClassVar

import msgspec

_DBL_MAX = 1.7976931348623157e308

#: A finite IEEE double. Decoding rejects NaN and +-inf (msgspec's range check fails on them).
Finite = Annotated[float, msgspec.Meta(ge=-_DBL_MAX, le=_DBL_MAX)]
Int32 = Annotated[int, msgspec.Meta(ge=-(2**31), le=2**31 - 1)]
Nanosec = Annotated[int, msgspec.Meta(ge=0, le=999_999_999)]


class _Msg(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """Base of all messages. ``ros_type`` names the ROS 2 type it mirrors."""

    ros_type: ClassVar[str] = ""


#: Bounds on what a stranger can make a service hold: names and frame ids up to 256 characters,
#: lists (joints, transforms) up to 256 entries. Real robots are far inside them.
MAX_NAME_LENGTH = 256
_NAME = msgspec.Meta(max_length=MAX_NAME_LENGTH)
_LIST = msgspec.Meta(max_length=256)


def _zeros(n: int):
    return lambda: [0.0] * n


# --- builtin_interfaces / std_msgs -------------------------------------------------------------


class Time(_Msg):
    """builtin_interfaces/msg/Time: seconds (int32) and nanoseconds (uint32, < 1e9)."""

    ros_type = "builtin_interfaces/msg/Time"
    sec: Int32 = 0
    nanosec: Nanosec = 0

    @classmethod
    def from_sec(cls, t: float) -> Time:
        """From seconds as a float (UNIX epoch or any other origin)."""
        if not math.isfinite(t):
            raise ValueError(f"stamp must be finite, got {t!r}")
        sec = math.floor(t)
        ns = round((t - sec) * 1e9)  # the fraction alone keeps the float's full resolution
        return cls.from_nanoseconds(sec * 1_000_000_000 + ns)

    @classmethod
    def from_nanoseconds(cls, ns: int) -> Time:
        return cls(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)

    @classmethod
    def now(cls) -> Time:
        return cls.from_nanoseconds(_time.time_ns())

    def to_sec(self) -> float:
        return self.sec + self.nanosec * 1e-9

    def to_nanoseconds(self) -> int:
        return self.sec * 1_000_000_000 + self.nanosec


class Header(_Msg):
    """std_msgs/msg/Header."""

    ros_type = "std_msgs/msg/Header"
    stamp: Time = msgspec.field(default_factory=Time)
    frame_id: Annotated[str, _NAME] = ""


class Float32(_Msg):
    """std_msgs/msg/Float32: what the Puzzlebot's firmware publishes per wheel (rad/s), no stamp.
    A NaN passes (the wire allows it); the wheel pairing rejects it with its own reason."""

    ros_type = "std_msgs/msg/Float32"
    data: float = 0.0


# --- geometry_msgs -----------------------------------------------------------------------------


class Point(_Msg):
    ros_type = "geometry_msgs/msg/Point"
    x: Finite = 0.0
    y: Finite = 0.0
    z: Finite = 0.0


class Vector3(_Msg):
    ros_type = "geometry_msgs/msg/Vector3"
    x: Finite = 0.0
    y: Finite = 0.0
    z: Finite = 0.0


class Quaternion(_Msg):
    """geometry_msgs/msg/Quaternion, (x, y, z, w); the default is the identity."""

    ros_type = "geometry_msgs/msg/Quaternion"
    x: Finite = 0.0
    y: Finite = 0.0
    z: Finite = 0.0
    w: Finite = 1.0


#: A row-major 6x6 covariance: exactly 36 finite numbers.
Covariance6x6 = Annotated[list[Finite], msgspec.Meta(min_length=36, max_length=36)]


class Pose(_Msg):
    ros_type = "geometry_msgs/msg/Pose"
    position: Point = msgspec.field(default_factory=Point)
    orientation: Quaternion = msgspec.field(default_factory=Quaternion)


class PoseStamped(_Msg):
    ros_type = "geometry_msgs/msg/PoseStamped"
    header: Header = msgspec.field(default_factory=Header)
    pose: Pose = msgspec.field(default_factory=Pose)


class PoseWithCovariance(_Msg):
    """Row-major 6x6 covariance, axis order (x, y, z, rot_x, rot_y, rot_z)."""

    ros_type = "geometry_msgs/msg/PoseWithCovariance"
    pose: Pose = msgspec.field(default_factory=Pose)
    covariance: Covariance6x6 = msgspec.field(default_factory=_zeros(36))


class Twist(_Msg):
    ros_type = "geometry_msgs/msg/Twist"
    linear: Vector3 = msgspec.field(default_factory=Vector3)
    angular: Vector3 = msgspec.field(default_factory=Vector3)


class TwistWithCovariance(_Msg):
    ros_type = "geometry_msgs/msg/TwistWithCovariance"
    twist: Twist = msgspec.field(default_factory=Twist)
    covariance: Covariance6x6 = msgspec.field(default_factory=_zeros(36))


class Transform(_Msg):
    ros_type = "geometry_msgs/msg/Transform"
    translation: Vector3 = msgspec.field(default_factory=Vector3)
    rotation: Quaternion = msgspec.field(default_factory=Quaternion)


class TransformStamped(_Msg):
    """header.frame_id is the parent frame, child_frame_id the child."""

    ros_type = "geometry_msgs/msg/TransformStamped"
    header: Header = msgspec.field(default_factory=Header)
    child_frame_id: Annotated[str, _NAME] = ""
    transform: Transform = msgspec.field(default_factory=Transform)


# --- nav_msgs / tf2_msgs / sensor_msgs ---------------------------------------------------------


class Odometry(_Msg):
    """nav_msgs/msg/Odometry: pose in header.frame_id, twist in child_frame_id."""

    ros_type = "nav_msgs/msg/Odometry"
    header: Header = msgspec.field(default_factory=Header)
    child_frame_id: Annotated[str, _NAME] = ""
    pose: PoseWithCovariance = msgspec.field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = msgspec.field(default_factory=TwistWithCovariance)


class TFMessage(_Msg):
    ros_type = "tf2_msgs/msg/TFMessage"
    transforms: Annotated[list[TransformStamped], _LIST] = msgspec.field(default_factory=list)


class JointState(_Msg):
    """sensor_msgs/msg/JointState: position in rad, velocity in rad/s, effort in N m."""

    ros_type = "sensor_msgs/msg/JointState"
    header: Header = msgspec.field(default_factory=Header)
    name: Annotated[list[Annotated[str, _NAME]], _LIST] = msgspec.field(default_factory=list)
    position: Annotated[list[Finite], _LIST] = msgspec.field(default_factory=list)
    velocity: Annotated[list[Finite], _LIST] = msgspec.field(default_factory=list)
    effort: Annotated[list[Finite], _LIST] = msgspec.field(default_factory=list)


Covariance3x3 = Annotated[list[Finite], msgspec.Meta(min_length=9, max_length=9)]


class Imu(_Msg):
    """sensor_msgs/Imu. Localisation uses angular_velocity.z (rad/s, about the frame's z, which
    REP-103 puts up) as the mean rate over the interval that ends at ``header.stamp``; a
    covariance whose first entry is -1 means "not provided", as in ROS."""

    ros_type = "sensor_msgs/msg/Imu"
    header: Header = msgspec.field(default_factory=Header)
    orientation: Quaternion = msgspec.field(default_factory=Quaternion)
    orientation_covariance: Covariance3x3 = msgspec.field(
        default_factory=lambda: [-1.0] + [0.0] * 8
    )
    angular_velocity: Vector3 = msgspec.field(default_factory=Vector3)
    angular_velocity_covariance: Covariance3x3 = msgspec.field(default_factory=lambda: [0.0] * 9)
    linear_acceleration: Vector3 = msgspec.field(default_factory=Vector3)
    linear_acceleration_covariance: Covariance3x3 = msgspec.field(
        default_factory=lambda: [-1.0] + [0.0] * 8
    )


# --- odos's own --------------------------------------------------------------------------------


class WheelEncoders(_Msg):
    """One stamped sample of both wheel encoders (odos_msgs/msg/WheelEncoders).

    Any of the three readings may be absent; localisation uses the best one present (ticks, then
    angle, then speed). Angles are cumulative wheel rotation in rad, speeds in rad/s, ticks the
    raw cumulative counter (which may wrap at the counter width; see ``encoder_counter_bits``).
    A speed is the mean over the interval that ends at ``header.stamp``.
    """

    ros_type = "odos_msgs/msg/WheelEncoders"
    header: Header = msgspec.field(default_factory=Header)
    right_angle: Finite | None = None
    left_angle: Finite | None = None
    right_speed: Finite | None = None
    left_speed: Finite | None = None
    right_ticks: int | None = None
    left_ticks: int | None = None


class SetPose(_Msg):
    """Request of ``{ns}/localisation/set_pose``: x, y in m, yaw in rad (odom frame)."""

    ros_type = "odos_msgs/srv/SetPose"
    # no defaults: a request must say where the robot is (an empty one must not mean the origin)
    x: Finite
    y: Finite
    yaw: Finite


class NodeInfo(_Msg):
    """Reply of a service's ``odos/info/...`` queryable: who it is and what it has counted."""

    ros_type = "odos_msgs/msg/NodeInfo"
    service: str
    ns: str
    host: str
    #: the process id on its host (for display: in a container it is 1; never an identity)
    pid: int
    version: str
    started: float
    counters: dict[str, int] = msgspec.field(default_factory=dict)
    #: the effective configuration the service runs with (every section, as in the TOML file)
    parameters: dict[str, Any] = msgspec.field(default_factory=dict)
    #: how long the handler now running has been running, s (0: idle); a frozen service shows
    busy_s: float = 0.0
    #: what it does on which keys: {"publishes" | "subscribes" | "serves": {key: ROS type}}
    endpoints: dict[str, dict[str, str]] = msgspec.field(default_factory=dict)
    #: the instance's identity: its Zenoh session id, unique across restarts and hosts (the last
    #: chunk of its liveliness and info keys)
    instance: str = ""
    #: s since the service started, on its own monotonic clock (``started`` is its wall clock,
    #: which may be off: a robot without NTP)
    uptime_s: float = 0.0


#: Every message type by its ROS name, for tools that decode by the Zenoh encoding.
MESSAGE_TYPES: dict[str, type[_Msg]] = {
    cls.ros_type: cls
    for cls in (
        Time,
        Header,
        Float32,
        Point,
        Vector3,
        Quaternion,
        Pose,
        PoseStamped,
        PoseWithCovariance,
        Twist,
        TwistWithCovariance,
        Transform,
        TransformStamped,
        Odometry,
        TFMessage,
        JointState,
        Imu,
        WheelEncoders,
        SetPose,
        NodeInfo,
    )
}
