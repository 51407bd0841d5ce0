"""Differential-drive kinematics: wheel motion <-> body motion.

Conventions (REP-103): x forward, y left, yaw counter-clockwise; a positive wheel angle moves its
side of the robot forward. Calibration multipliers are diff_drive_controller's.
"""

from __future__ import annotations

import numpy as np

from .parameters import KinematicsParameters


class DiffDriveKinematics:
    """The model of :class:`KinematicsParameters` (radii and separation with their calibration
    multipliers applied), with its Jacobian computed once for the hot path."""

    def __init__(self, parameters: KinematicsParameters | None = None):
        p = parameters or KinematicsParameters()
        for name in (
            "wheel_radius",
            "wheel_separation",
            "left_wheel_radius_multiplier",
            "right_wheel_radius_multiplier",
            "wheel_separation_multiplier",
        ):
            value = getattr(p, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"kinematics.{name}: must be a finite number > 0, got {value!r}")
        self.parameters = p
        self.right_radius = p.wheel_radius * p.right_wheel_radius_multiplier  # m
        self.left_radius = p.wheel_radius * p.left_wheel_radius_multiplier  # m
        self.separation = p.wheel_separation * p.wheel_separation_multiplier  # m
        rr, rl, b = self.right_radius, self.left_radius, self.separation
        #: d(ds, dtheta)/d(dphi_r, dphi_l) as plain floats (hot path)
        self.jacobian = (0.5 * rr, 0.5 * rl, rr / b, -rl / b)

    def body_increment(self, dphi_right, dphi_left):
        """Wheel angle increments (rad) -> arc length ds (m) and heading change dtheta (rad)."""
        sr = self.right_radius * dphi_right
        sl = self.left_radius * dphi_left
        return 0.5 * (sr + sl), (sr - sl) / self.separation

    def wheel_increment(self, ds, dtheta):
        """Inverse of :meth:`body_increment`; also maps (v, w) to wheel speeds (rad/s)."""
        half = 0.5 * dtheta * self.separation
        return (ds + half) / self.right_radius, (ds - half) / self.left_radius
