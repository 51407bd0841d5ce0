"""TF core: transforms (every quaternion and yaw helper), a tf2-style buffer, URDF to
transforms, the REP-105 check, and conversions to the wire's messages. No middleware here."""

from ..geometry import (
    RigidTransform,
    quaternion_from_axis_angle,
    quaternion_from_rpy,
    quaternion_from_yaw,
    rpy_from_quaternion,
    slerp,
    wrap_angle,
    yaw_from_quaternion,
)
from .buffer import (
    NANOSECONDS_PER_SECOND,
    ConnectivityException,
    ExtrapolationException,
    InvalidTransformError,
    LookupException,
    LoopError,
    TfBuffer,
    TransformError,
    validate_transform,
)
from .messages import insert_message, quaternion_msg_from_yaw, transform_stamped, yaw_of
from .rep105 import check_tree
from .urdf import (
    MOVING_TYPES,
    JointModel,
    RobotModel,
    UrdfError,
    parse_urdf,
    read_robot_description,
)

__all__ = [
    "NANOSECONDS_PER_SECOND",
    "ConnectivityException",
    "ExtrapolationException",
    "InvalidTransformError",
    "validate_transform",
    "LookupException",
    "LoopError",
    "TfBuffer",
    "TransformError",
    "insert_message",
    "quaternion_msg_from_yaw",
    "transform_stamped",
    "yaw_of",
    "check_tree",
    "RigidTransform",
    "quaternion_from_axis_angle",
    "quaternion_from_rpy",
    "quaternion_from_yaw",
    "rpy_from_quaternion",
    "slerp",
    "wrap_angle",
    "yaw_from_quaternion",
    "MOVING_TYPES",
    "JointModel",
    "RobotModel",
    "UrdfError",
    "parse_urdf",
    "read_robot_description",
]
