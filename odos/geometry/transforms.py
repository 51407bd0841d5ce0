"""Rigid transforms in 3D with numpy: quaternions (x, y, z, w), composition, slerp, RPY.

A transform maps points of the child frame into the parent frame: p_parent = R p_child + t.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: how far a quaternion's |q|^2 may be from 1 and still be a rotation: tf2's
#: QUATERNION_NORMALIZATION_TOLERANCE (tf_tree's buffer, pose logs)
QUATERNION_NORM2_TOLERANCE = 1e-2


def quaternion_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Fixed-axis roll (x), pitch (y), yaw (z), as URDF and tf2 use.

    R = Rz(yaw) Ry(pitch) Rx(roll).
    """
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy,
        ]
    )


def quaternion_from_yaw(yaw: float) -> np.ndarray:
    """(x, y, z, w) of a rotation by ``yaw`` rad about z."""
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def yaw_from_quaternion(x, y, z, w):
    """Rotation about z (rad, in [-pi, pi]) of a quaternion; scalars or numpy arrays alike.
    Exact for any unit quaternion, not only planar ones (the z-y-x Euler yaw), and the same
    for any length of it, as tf2's getYaw: w^2 + x^2 - y^2 - z^2 is 1 - 2 (y^2 + z^2) times
    the squared length (with the latter, a quaternion 0.4 % long, which readers accept as
    unit, read 0.25 degrees off)."""
    if isinstance(w, (float, int)):
        return math.atan2(2 * (w * z + x * y), w * w + x * x - y * y - z * z)
    x, y, z, w = (np.asarray(v, dtype=float) for v in (x, y, z, w))
    return np.arctan2(2 * (w * z + x * y), w * w + x * x - y * y - z * z)


_TWO_PI_BELOW = math.nextafter(2.0 * math.pi, 0.0)


def wrap_angle(theta, out: np.ndarray | None = None):
    """An angle (rad) into [-pi, pi); a Python float stays a float, arrays stay arrays. With
    ``out`` (a float array, which may be ``theta`` itself) the result is written there by a
    cheaper formula, exact to a rounding of theta (for headings a cumulative sum keeps small)."""
    if isinstance(theta, float):
        return (theta + math.pi) % (2.0 * math.pi) - math.pi
    if out is None:
        return (np.asarray(theta) + np.pi) % (2.0 * np.pi) - np.pi
    # t - 2 pi floor(t / 2 pi) with t = theta + pi: four cheap operations where np.remainder
    # costs 12 ns an element here; the clip keeps a rounding from landing outside [0, 2 pi)
    t = np.add(theta, np.pi, out=out)
    k = np.multiply(t, 1.0 / (2.0 * np.pi))
    np.floor(k, out=k)
    k *= 2.0 * np.pi
    t -= k
    np.clip(t, 0.0, _TWO_PI_BELOW, out=t)
    t -= np.pi
    return t


def quaternion_from_axis_angle(axis, angle: float) -> np.ndarray:
    ax, ay, az = (float(v) for v in axis)  # plain floats: a wheel joint's hot path, 100 Hz
    n = math.sqrt(ax * ax + ay * ay + az * az)
    if n == 0:
        raise ValueError("axis: zero vector")
    s = math.sin(angle / 2) / n
    return np.array([ax * s, ay * s, az * s, math.cos(angle / 2)])


def rpy_from_quaternion(q) -> tuple[float, float, float]:
    x, y, z, w = q
    n2 = x * x + y * y + z * z + w * w or 1.0  # of any length, as yaw_from_quaternion
    roll = math.atan2(2 * (w * x + y * z), w * w - x * x - y * y + z * z)
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x) / n2)))
    return roll, pitch, yaw_from_quaternion(x, y, z, w)


def quaternion_multiply(a, b) -> np.ndarray:
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quaternion_conjugate(q) -> np.ndarray:
    return np.array([-q[0], -q[1], -q[2], q[3]])


def rotation_matrix(q) -> np.ndarray:
    """The 3x3 rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rotate(q, v) -> np.ndarray:
    """Rotate vector v by unit quaternion q."""
    qv = np.array([v[0], v[1], v[2], 0.0])
    return quaternion_multiply(quaternion_multiply(q, qv), quaternion_conjugate(q))[:3]


def slerp(q0, q1, s: float) -> np.ndarray:
    """Spherical linear interpolation, s in [0, 1], along the shorter arc."""
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    dot = float(np.dot(q0, q1))
    if dot < 0:
        q1, dot = -q1, -dot
    if dot > 0.9995:  # nearly parallel: lerp is exact to rounding and avoids 0/0
        q = q0 + s * (q1 - q0)
        return q / np.linalg.norm(q)
    theta = math.acos(dot)
    return (math.sin((1 - s) * theta) * q0 + math.sin(s * theta) * q1) / math.sin(theta)


@dataclass(frozen=True)
class RigidTransform:
    translation: np.ndarray  # (3,) m
    rotation: np.ndarray  # (4,) unit quaternion x, y, z, w

    @staticmethod
    def identity() -> RigidTransform:
        return RigidTransform(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))

    @staticmethod
    def from_xyz_rpy(xyz, rpy) -> RigidTransform:
        return RigidTransform(np.asarray(xyz, dtype=float), quaternion_from_rpy(*rpy))

    def __matmul__(self, other: RigidTransform) -> RigidTransform:
        """self * other: first other, then self (parent<-mid composed with mid<-child)."""
        return RigidTransform(
            self.translation + rotate(self.rotation, other.translation),
            quaternion_multiply(self.rotation, other.rotation),
        )

    def inverse(self) -> RigidTransform:
        qc = quaternion_conjugate(self.rotation)
        return RigidTransform(-rotate(qc, self.translation), qc)

    def apply(self, point) -> np.ndarray:
        return self.translation + rotate(self.rotation, point)

    def interpolate(self, other: RigidTransform, s: float) -> RigidTransform:
        """Linear in translation, slerp in rotation (tf2's rule)."""
        return RigidTransform(
            self.translation + s * (other.translation - self.translation),
            slerp(self.rotation, other.rotation, s),
        )
