"""Trajectories from ROS-shaped messages given as plain dicts (decoded MessagePack, bag rows)."""

from __future__ import annotations

import numpy as np

from ..tf.messages import yaw_of
from .trajectory import Trajectory

#: (x, y, yaw) rows and columns of a 6x6 ROS covariance
PLANAR_INDEX = (0, 1, 5)


def _stamps(rows: list[dict]) -> np.ndarray:
    return np.array(
        [r["header"]["stamp"]["sec"] + r["header"]["stamp"]["nanosec"] * 1e-9 for r in rows]
    )


def _pose_columns(poses: list[dict]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """x, y and the yaw of geometry_msgs/Pose dicts, the yaw taken from the full quaternion."""
    return (
        np.array([p["position"]["x"] for p in poses]),
        np.array([p["position"]["y"] for p in poses]),
        np.array([yaw_of(p["orientation"]) for p in poses]),
    )


def from_odometry(rows: list[dict], name: str = "") -> Trajectory:
    """nav_msgs/Odometry dicts -> pose, twist and the (x, y, yaw) covariance."""
    x, y, theta = _pose_columns([r["pose"]["pose"] for r in rows])
    cov = np.array(
        [
            np.array(r["pose"]["covariance"]).reshape(6, 6)[np.ix_(PLANAR_INDEX, PLANAR_INDEX)]
            for r in rows
        ]
    ).reshape(-1, 3, 3)
    return Trajectory(
        _stamps(rows),
        x,
        y,
        theta,
        np.array([r["twist"]["twist"]["linear"]["x"] for r in rows]),
        np.array([r["twist"]["twist"]["angular"]["z"] for r in rows]),
        cov,
        name=name,
    )


def from_pose_stamped(rows: list[dict], name: str = "") -> Trajectory:
    """geometry_msgs/PoseStamped dicts -> poses (no twist, no covariance)."""
    x, y, theta = _pose_columns([r["pose"] for r in rows])
    return Trajectory(_stamps(rows), x, y, theta, name=name)
