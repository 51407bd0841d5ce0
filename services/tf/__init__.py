"""TF core: transforms, a tf2-style buffer and URDF to transforms. No middleware here."""

from .buffer import (NS, ConnectivityException, ExtrapolationException, InvalidTransformError,
                     LookupException, LoopError, TfBuffer, TransformError)
from .transforms import (RigidTransform, quaternion_from_axis_angle, quaternion_from_rpy,
                         quaternion_from_yaw, rpy_from_quaternion, slerp)
from .rep105 import check_tree
from .urdf import JointModel, RobotModel, UrdfError, parse_urdf, read_robot_description

__all__ = [
    "NS", "ConnectivityException", "ExtrapolationException", "InvalidTransformError",
    "LookupException", "LoopError", "TfBuffer", "TransformError", "RigidTransform",
    "quaternion_from_axis_angle", "quaternion_from_rpy", "quaternion_from_yaw",
    "rpy_from_quaternion", "slerp", "JointModel", "RobotModel", "UrdfError", "parse_urdf",
    "read_robot_description", "check_tree",
]
