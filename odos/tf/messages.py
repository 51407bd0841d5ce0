"""Between the wire's ROS-shaped messages (schemas) and the TF core's numpy transforms."""

from __future__ import annotations

import math

from schemas import Header, Quaternion, Time, Transform, TransformStamped, Vector3

from ..geometry import RigidTransform, yaw_from_quaternion
from .buffer import TfBuffer


def quaternion_msg_from_yaw(yaw: float) -> Quaternion:
    """geometry_msgs/Quaternion of a rotation by ``yaw`` rad about z (plain floats: this is on
    every odom's path, where a numpy array per call costs more than the odometry)."""
    half = 0.5 * float(yaw)
    return Quaternion(z=math.sin(half), w=math.cos(half))


def yaw_of(q: Quaternion | dict) -> float:
    """The yaw (rad) of a geometry_msgs/Quaternion, given as a Struct or a plain dict."""
    if isinstance(q, dict):
        return yaw_from_quaternion(
            float(q.get("x", 0.0)),
            float(q.get("y", 0.0)),
            float(q.get("z", 0.0)),
            float(q.get("w", 1.0)),
        )
    return yaw_from_quaternion(q.x, q.y, q.z, q.w)


def transform_stamped(parent: str, child: str, stamp: Time, tf: RigidTransform) -> TransformStamped:
    """geometry_msgs/TransformStamped of ``tf`` (child data into parent)."""
    t, q = tf.translation, tf.rotation
    return TransformStamped(
        header=Header(stamp=stamp, frame_id=parent),
        child_frame_id=child,
        transform=Transform(
            translation=Vector3(x=float(t[0]), y=float(t[1]), z=float(t[2])),
            rotation=Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        ),
    )


def insert_message(
    buffer: TfBuffer, msg: TransformStamped, static: bool, authority: str = ""
) -> None:
    """Put one TransformStamped into a buffer (its checks raise InvalidTransformError)."""
    t, q = msg.transform.translation, msg.transform.rotation
    buffer.set_transform(
        msg.header.frame_id,
        msg.child_frame_id,
        msg.header.stamp.to_nanoseconds(),
        (t.x, t.y, t.z),
        (q.x, q.y, q.z, q.w),
        static=static,
        authority=authority,
    )
