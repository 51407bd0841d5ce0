"""TF core: transforms (every quaternion and yaw helper), a tf2-style buffer, URDF to
transforms, the REP-105 check, and conversions to the wire's messages. No middleware here."""

from typing import TYPE_CHECKING

from .._lazy import lazy_exports

if TYPE_CHECKING:  # the names a type checker and a reader see; loaded on first use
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

# odos.tf.urdf loads urdfdom-py, lxml and yaml (~50 ms of a process start): only a
# process that reads a robot description pays for them
__getattr__ = lazy_exports(
    __name__,
    {
        "RigidTransform": ".geometry",
        "quaternion_from_axis_angle": ".geometry",
        "quaternion_from_rpy": ".geometry",
        "quaternion_from_yaw": ".geometry",
        "rpy_from_quaternion": ".geometry",
        "slerp": ".geometry",
        "wrap_angle": ".geometry",
        "yaw_from_quaternion": ".geometry",
        "NANOSECONDS_PER_SECOND": "buffer",
        "ConnectivityException": "buffer",
        "ExtrapolationException": "buffer",
        "InvalidTransformError": "buffer",
        "LookupException": "buffer",
        "LoopError": "buffer",
        "TfBuffer": "buffer",
        "TransformError": "buffer",
        "validate_transform": "buffer",
        "insert_message": "messages",
        "quaternion_msg_from_yaw": "messages",
        "transform_stamped": "messages",
        "yaw_of": "messages",
        "check_tree": "rep105",
        "MOVING_TYPES": "urdf",
        "JointModel": "urdf",
        "RobotModel": "urdf",
        "UrdfError": "urdf",
        "parse_urdf": "urdf",
        "read_robot_description": "urdf",
    },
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
