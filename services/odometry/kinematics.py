"""Differential-drive kinematics: wheel motion <-> body motion.

Conventions (REP-103): x forward, y left, yaw counter-clockwise; a positive wheel angle moves its
side of the robot forward. Calibration multipliers are diff_drive_controller's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DiffDriveKinematics:
    wheel_radius: float = 0.05  # m
    wheel_separation: float = 0.19  # m
    left_wheel_radius_multiplier: float = 1.0
    right_wheel_radius_multiplier: float = 1.0
    wheel_separation_multiplier: float = 1.0

    def __post_init__(self) -> None:
        for name in ("wheel_radius", "wheel_separation", "left_wheel_radius_multiplier",
                     "right_wheel_radius_multiplier", "wheel_separation_multiplier"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")
        rr, rl, b = self.right_radius, self.left_radius, self.separation
        # d(ds, dtheta)/d(dphi_r, dphi_l) as plain floats, computed once (hot path)
        object.__setattr__(self, "jacobian", (0.5 * rr, 0.5 * rl, rr / b, -rl / b))

    @property
    def right_radius(self) -> float:
        return self.wheel_radius * self.right_wheel_radius_multiplier

    @property
    def left_radius(self) -> float:
        return self.wheel_radius * self.left_wheel_radius_multiplier

    @property
    def separation(self) -> float:
        return self.wheel_separation * self.wheel_separation_multiplier

    def body_increment(self, dphi_right, dphi_left):
        """Wheel angle increments (rad) -> arc length ds (m) and heading change dtheta (rad)."""
        sr = self.right_radius * dphi_right
        sl = self.left_radius * dphi_left
        return 0.5 * (sr + sl), (sr - sl) / self.separation

    def wheel_increment(self, ds, dtheta):
        """Inverse of :meth:`body_increment`; also maps (v, w) to wheel speeds (rad/s)."""
        half = 0.5 * dtheta * self.separation
        return (ds + half) / self.right_radius, (ds - half) / self.left_radius

