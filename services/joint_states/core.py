"""Wheel joint states, like joint_state_broadcaster: the **measured** wheel positions when the
encoders report positions (ticks or angles: cumulative, unwrapped, from the first reading on,
so a restart of this process changes nothing), with the wheel speeds in the velocity field.
Only when the wheels report speeds alone are the positions integrated, from the odometry twist
through the same kinematic parameters as localisation (inverse kinematics of (v, w), exact when
the twist is the mean over each interval, as localisation publishes it)."""

from __future__ import annotations

import logging
import math

import msgspec

from odos.config import Settings
from odos.odometry import DiffDriveKinematics, Status, WheelOdometry
from odos.odometry.stamps import REFUSED, RESYNC, StreamClock
from odos.tf import RobotModel, UrdfError
from schemas import Header, JointState, Odometry, WheelEncoders

log = logging.getLogger("odos.joint_states")


class WheelJoints:
    def __init__(self, settings: Settings, robot: RobotModel):
        p = settings.joint_states
        for name in (p.right_wheel_joint, p.left_wheel_joint):
            j = robot.joints.get(name)
            if j is None or j.type not in ("continuous", "revolute"):
                raise UrdfError(
                    f"joint_states: {name!r} is not a continuous or revolute joint "
                    f"of the robot description"
                )
        self.names = [p.right_wheel_joint, p.left_wheel_joint]
        self.kin = DiffDriveKinematics(settings.kinematics)
        self.position = [0.0, 0.0]  # rad, cumulative
        self.last_ns: int | None = None
        self.max_wheel_speed = settings.kinematics.max_wheel_speed
        self.warnings: list[str] = []  # for the service to log through its rate limit
        self.kinematics = settings.kinematics
        self.measured = False  # positions come from the encoders (then odom is not integrated)
        # localisation's own wheel-position rules (no gyro: joint_states needs no heading)
        loc = msgspec.structs.replace(settings.localisation, imu_fusion="off")
        self.wheels = WheelOdometry(loc, settings.kinematics)
        self._origin = [0.0, 0.0]  # rad, the first reading's angles
        self.odom_clock = StreamClock(
            loc.clock_tolerance,
            loc.resync_samples,
            loc.time_jump_reset,
            max(loc.max_gap, 1.0),
            name="odom stamp",
        )

    def from_wheels(self, msg: WheelEncoders, received: float | None = None) -> JointState | None:
        """Measured positions (rad) and speeds (rad/s) of an encoder sample; None when the
        sample has speeds only (positions then come from the odometry). The rules (reference,
        counter and angle wrap, plausibility, resync, the time policy) are localisation's own:
        the same WheelOdometry, whose wheel_angles sum the increments it accepts."""
        if msg.right_ticks is not None and msg.left_ticks is not None:
            kind, reading = "ticks", (msg.right_ticks, msg.left_ticks)
        elif msg.right_angle is not None and msg.left_angle is not None:
            kind, reading = "angles", (msg.right_angle, msg.left_angle)
        else:
            return None
        o = self.wheels
        first = o.stamp is None and not self.measured
        t = msg.header.stamp.to_sec()
        if kind == "ticks":
            u = o.update_ticks(t, reading[0], reading[1], received)
        else:
            u = o.update_angles(t, float(reading[0]), float(reading[1]), received)
        if u.status is Status.REJECTED:
            raise ValueError(u.reason)
        if first:  # the first reading is where the wheels are: positions from the encoders
            per = 2 * math.pi / self.kinematics.ticks_per_revolution if kind == "ticks" else 1.0
            self._origin = [reading[0] * per, reading[1] * per]
        if u.resync:
            self.warnings.append(f"wheel positions re-referenced ({u.reason})")
        self.measured = True
        moved = u.status is Status.INTEGRATED
        speeds = o.wheel_speeds if moved else (msg.right_speed or 0.0, msg.left_speed or 0.0)
        self.position = [a + b for a, b in zip(self._origin, o.wheel_angles, strict=True)]
        return JointState(
            header=Header(stamp=msg.header.stamp),
            name=list(self.names),
            position=list(self.position),
            velocity=[float(v) for v in speeds],
        )

    def from_odometry(self, msg: Odometry, received: float | None = None) -> JointState | None:
        """Positions integrated from the twist, for wheels that report speeds only (None once
        the encoders report positions)."""
        if self.measured:
            return None
        ns = msg.header.stamp.to_nanoseconds()
        t = msg.twist.twist
        speeds = self.kin.wheel_increment(t.linear.x, t.angular.z)  # rad/s
        for name, speed in zip(("right", "left"), speeds, strict=False):
            if not math.isfinite(speed) or abs(speed) > self.max_wheel_speed:
                raise ValueError(
                    f"implausible twist: {name} wheel {speed:.4g} rad/s "
                    f"(max_wheel_speed {self.max_wheel_speed:g})"
                )
        # the one time policy; the twist tells an odom sent again from a new one
        verdict = self.odom_clock.check(ns / 1e9, received, (t.linear.x, t.angular.z))
        if verdict.kind == REFUSED:
            raise ValueError(verdict.reason)
        if verdict.kind == RESYNC:  # a restarted localisation: positions go on from here
            self.warnings.append(f"wheel positions re-referenced ({verdict.reason})")
        elif self.last_ns is not None:
            dt = (ns - self.last_ns) / 1e9
            self.position = [p + s * dt for p, s in zip(self.position, speeds, strict=False)]
        self.last_ns = ns
        return JointState(
            header=Header(stamp=msg.header.stamp),
            name=list(self.names),
            position=list(self.position),
            velocity=[float(s) for s in speeds],
        )
