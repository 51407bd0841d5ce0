"""Wheel joint states, like joint_state_broadcaster: the **measured** wheel positions when the
encoders report positions (ticks or angles: cumulative, unwrapped, from the first reading on,
so a restart of this process changes nothing), with the wheel speeds in the velocity field.
Only when the wheels report speeds alone are the positions integrated, from the odometry twist
through the same kinematic parameters as localisation (inverse kinematics of (v, w), exact when
the twist is the mean over each interval, as localisation publishes it)."""

from __future__ import annotations

import logging
import math

from odos.config import Settings
from odos.odometry import DiffDriveKinematics, tick_difference, wrap_angle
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
        self.angle_wrap = settings.localisation.wheel_angle_wrap
        self.measured = False  # positions come from the encoders (then odom is not integrated)
        self._last_reading: tuple | None = None  # (kind, right, left, stamp ns)

    def from_wheels(self, msg: WheelEncoders) -> JointState | None:
        """Measured positions (rad) and speeds (rad/s) of an encoder sample; None when the
        sample has speeds only (positions then come from the odometry)."""
        if msg.right_ticks is not None and msg.left_ticks is not None:
            kind, reading = "ticks", (msg.right_ticks, msg.left_ticks)
        elif msg.right_angle is not None and msg.left_angle is not None:
            kind, reading = "angles", (msg.right_angle, msg.left_angle)
        else:
            return None
        ns = msg.header.stamp.to_nanoseconds()
        last = self._last_reading
        if last is None or last[0] != kind or ns <= last[3]:
            if last is not None and ns <= last[3]:
                self.warnings.append(
                    f"time moved backwards ({ns / 1e9:.3f} s): wheel positions re-referenced"
                )
            start = self._angles(kind, reading, None) if last is None else self.position
            self.position = list(start)
            speeds = (msg.right_speed or 0.0, msg.left_speed or 0.0)
        else:
            step = self._angles(kind, reading, last)
            dt = (ns - last[3]) / 1e9
            speeds = tuple(d / dt for d in step)
            for name, speed in zip(("right", "left"), speeds, strict=False):
                if abs(speed) > self.max_wheel_speed:
                    raise ValueError(
                        f"implausible {name} wheel: {speed:.4g} rad/s (max_wheel_speed "
                        f"{self.max_wheel_speed:g})"
                    )
            self.position = [p + d for p, d in zip(self.position, step, strict=False)]
        self._last_reading = (kind, *reading, ns)
        self.measured = True
        return JointState(
            header=Header(stamp=msg.header.stamp),
            name=list(self.names),
            position=list(self.position),
            velocity=[float(v) for v in speeds],
        )

    def _angles(self, kind: str, reading, last) -> tuple[float, float]:
        """The absolute angles of a first reading (last None), else the increments since it."""
        k = self.kinematics
        if kind == "ticks":
            per_tick = 2 * math.pi / k.ticks_per_revolution
            if last is None:
                return tuple(t * per_tick for t in reading)
            return tuple(
                tick_difference(t, p, k.encoder_counter_bits) * per_tick
                for t, p in zip(reading, last[1:3], strict=False)
            )
        if last is None:
            return tuple(float(a) for a in reading)
        d = tuple(a - p for a, p in zip(reading, last[1:3], strict=False))
        return tuple(wrap_angle(float(x)) for x in d) if self.angle_wrap else d

    def from_odometry(self, msg: Odometry) -> JointState | None:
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
        if self.last_ns is not None and ns < self.last_ns:
            self.warnings.append(
                f"time moved backwards ({ns / 1e9:.3f} s < "
                f"{self.last_ns / 1e9:.3f} s): wheel positions reset"
            )
            self.position = [0.0, 0.0]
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
