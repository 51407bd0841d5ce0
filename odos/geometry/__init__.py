"""Geometry: rigid transforms in 3D with numpy (quaternions x, y, z, w; composition, slerp, RPY)
and the heading helpers (yaw, wrap_angle). Pure and light: numpy only, so the odometry and the
trajectory tools load neither URDF parsing nor the wire's messages (odos.tf re-exports it all)."""

from .transforms import (
    QUATERNION_NORM2_TOLERANCE,
    RigidTransform,
    quaternion_conjugate,
    quaternion_from_axis_angle,
    quaternion_from_rpy,
    quaternion_from_yaw,
    quaternion_multiply,
    rotate,
    rotation_matrix,
    rpy_from_quaternion,
    slerp,
    wrap_angle,
    yaw_from_quaternion,
)

__all__ = [
    "QUATERNION_NORM2_TOLERANCE",
    "RigidTransform",
    "quaternion_conjugate",
    "quaternion_from_axis_angle",
    "quaternion_from_rpy",
    "quaternion_from_yaw",
    "quaternion_multiply",
    "rotate",
    "rotation_matrix",
    "rpy_from_quaternion",
    "slerp",
    "wrap_angle",
    "yaw_from_quaternion",
]
