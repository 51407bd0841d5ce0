"""odos's contract: ROS-shaped messages, their wire codec and the key expressions."""

from .codec import Codec, DecodeError, encoding_for, to_builtins, type_from_encoding
from .keys import DEFAULT_NS, INFO_ALL, LIVELINESS_ALL, Keys, info_key, liveliness_key, validate_ns
from .messages import (
    MESSAGE_TYPES, Float32, Header, Imu, JointState, NodeInfo, Odometry, Point, Pose, PoseStamped,
    PoseWithCovariance, Quaternion, SetPose, TFMessage, Time, Transform, TransformStamped, Twist,
    TwistWithCovariance, Vector3, WheelEncoders,
)

__all__ = [
    "Codec", "DecodeError", "encoding_for", "to_builtins", "type_from_encoding",
    "DEFAULT_NS", "INFO_ALL", "LIVELINESS_ALL", "Keys", "info_key", "liveliness_key",
    "validate_ns", "MESSAGE_TYPES", "Float32", "Header", "Imu", "JointState", "NodeInfo", "Odometry", "Point",
    "Pose", "PoseStamped", "PoseWithCovariance", "Quaternion", "SetPose", "TFMessage", "Time",
    "Transform", "TransformStamped", "Twist", "TwistWithCovariance", "Vector3", "WheelEncoders",
]
