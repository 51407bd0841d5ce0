"""Wheel joint states from the odometry twist, through the same kinematic parameters as
localisation: wheel speed = inverse kinematics of (v, w); position = its integral over the odom
stamps (exact when the twist is the mean over each interval, as localisation publishes it)."""

from __future__ import annotations

import logging
import math

from schemas import Header, JointState, Odometry

from odos.config import Settings
from odos.odometry import DiffDriveKinematics
from odos.tf import RobotModel, UrdfError

log = logging.getLogger("odos.joint_states")


class WheelJoints:
    def __init__(self, settings: Settings, robot: RobotModel):
        p = settings.joint_states
        for name in (p.right_wheel_joint, p.left_wheel_joint):
            j = robot.joints.get(name)
            if j is None or j.type not in ("continuous", "revolute"):
                raise UrdfError(f"joint_states: {name!r} is not a continuous or revolute joint "
                                f"of the robot description")
        self.names = [p.right_wheel_joint, p.left_wheel_joint]
        self.kin = DiffDriveKinematics(settings.kinematics)
        self.position = [0.0, 0.0]  # rad, cumulative
        self.last_ns: int | None = None
        self.max_wheel_speed = settings.kinematics.max_wheel_speed
        self.warnings: list[str] = []  # for the service to log through its rate limit

    def from_odometry(self, msg: Odometry) -> JointState:
        ns = msg.header.stamp.to_nanoseconds()
        t = msg.twist.twist
        speeds = self.kin.wheel_increment(t.linear.x, t.angular.z)  # rad/s
        for name, speed in zip(("right", "left"), speeds):
            if not math.isfinite(speed) or abs(speed) > self.max_wheel_speed:
                raise ValueError(f"implausible twist: {name} wheel {speed:.4g} rad/s "
                                 f"(max_wheel_speed {self.max_wheel_speed:g})")
        if self.last_ns is not None and ns < self.last_ns:
            self.warnings.append(f"time moved backwards ({ns / 1e9:.3f} s < "
                                 f"{self.last_ns / 1e9:.3f} s): wheel positions reset")
            self.position = [0.0, 0.0]
        elif self.last_ns is not None:
            dt = (ns - self.last_ns) / 1e9
            self.position = [p + s * dt for p, s in zip(self.position, speeds)]
        self.last_ns = ns
        return JointState(header=Header(stamp=msg.header.stamp), name=list(self.names),
                          position=list(self.position), velocity=[float(s) for s in speeds])
