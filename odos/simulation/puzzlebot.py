"""A kinematic Puzzlebot: what its encoders report and where it really is.

The encoders measure the wheel angles exactly (up to tick quantisation); the ground moves under
each wheel by r_true * (dphi + slip), slip ~ N(0, k |dphi|) (rad^2 per rad, the noise model of
localisation). Systematic errors are true radii and separation that differ from the nominal.
Pure: no clock, no middleware; the bridge service steps it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

import msgspec

from ..odometry import (DiffDriveKinematics, KinematicsParameters, pose_increment, wrap_angle,
                       wrap_counter)
from .parameters import SimulationParameters


@dataclass
class EncoderReading:
    t: float  # s
    right_angle: float  # rad, cumulative, as the encoder knows it (quantised to ticks)
    left_angle: float
    right_speed: float  # rad/s, mean over the last step
    left_speed: float
    right_ticks: int  # raw counter (wraps at the counter width)
    left_ticks: int


class PuzzlebotSim:
    def __init__(self, kinematics: KinematicsParameters | None = None,
                 parameters: SimulationParameters | None = None, t0: float = 0.0):
        kinematics = kinematics or KinematicsParameters()
        p = parameters or SimulationParameters()
        self.nominal = DiffDriveKinematics(kinematics)
        # the real robot: nominal geometry times its (unknown to odometry) systematic errors;
        # the configured multipliers are odometry's belief, not the robot's truth
        self.true = DiffDriveKinematics(msgspec.structs.replace(
            kinematics, wheel_separation=kinematics.wheel_separation * (1 + p.separation_error),
            wheel_separation_multiplier=1.0, left_wheel_radius_multiplier=1 + p.left_radius_error,
            right_wheel_radius_multiplier=1 + p.right_radius_error))
        self.ticks_per_revolution = kinematics.ticks_per_revolution
        self.counter_bits = kinematics.encoder_counter_bits
        self.noise = (p.noise_kr, p.noise_kl)
        self.rng = np.random.default_rng(p.seed)
        self.t = t0
        self.x = self.y = self.theta = 0.0  # true pose in odom, m and rad
        self.phi = [0.0, 0.0]  # true wheel angles since start, rad (right, left)
        self.initial_ticks = (p.initial_ticks_right, p.initial_ticks_left)

    def step(self, dt: float, v: float, w: float) -> EncoderReading:
        """Drive for dt seconds at the commanded body velocity (m/s, rad/s)."""
        wr, wl = self.nominal.wheel_increment(v, w)  # the board's controller uses nominal values
        dphi = (wr * dt, wl * dt)
        slip = [self.rng.normal(0.0, math.sqrt(k * abs(d))) if k > 0 and d else 0.0
                for k, d in zip(self.noise, dphi)]
        ds, dth = self.true.body_increment(dphi[0] + slip[0], dphi[1] + slip[1])
        dx, dy = pose_increment(self.theta, ds, dth, "exact")
        self.x += float(dx)
        self.y += float(dy)
        self.theta = float(wrap_angle(self.theta + dth))
        self.phi = [self.phi[0] + dphi[0], self.phi[1] + dphi[1]]
        self.t += dt
        return self.reading(dphi[0] / dt, dphi[1] / dt)

    def reading(self, right_speed: float = 0.0, left_speed: float = 0.0) -> EncoderReading:
        """What the encoders report now."""
        scale = self.ticks_per_revolution / (2 * math.pi)
        ticks = [math.floor(p * scale) + t0 for p, t0 in zip(self.phi, self.initial_ticks)]
        return EncoderReading(
            t=self.t, right_angle=ticks[0] / scale, left_angle=ticks[1] / scale,
            right_speed=right_speed, left_speed=left_speed,
            right_ticks=wrap_counter(ticks[0], self.counter_bits),
            left_ticks=wrap_counter(ticks[1], self.counter_bits))


def square_path(t: float, side: float, v: float, w: float) -> tuple[float, float]:
    """(v, w) at time t (s) on a square of the given side, driven counter-clockwise."""
    straight, turn = side / v, (math.pi / 2) / w
    phase = t % (straight + turn)
    return (v, 0.0) if phase < straight else (0.0, w)


def circle_path(t: float, side: float, v: float, w: float) -> tuple[float, float]:
    """A circle of diameter ``side``."""
    return v, v / (side / 2)


def umbmark_path(t: float, side: float, v: float, w: float) -> tuple[float, float]:
    """UMBmark's bidirectional square, by odometry: one square counter-clockwise, a pause of 5 s
    (measure the true pose: the simulator publishes it on ground_truth), one clockwise, then
    standing still. The board follows the nominal model, so the commanded motion is exactly
    what odometry believes: sides end where odometry says they do."""
    straight, turn = side / v, (math.pi / 2) / w
    loop = 4 * (straight + turn)
    pause = 5.0
    if t < loop:
        return square_path(t, side, v, w)
    if loop + pause <= t < 2 * loop + pause:
        v_, w_ = square_path(t - loop - pause, side, v, w)
        return v_, -w_
    return 0.0, 0.0


PATHS = {"square": square_path, "circle": circle_path, "umbmark": umbmark_path,
         "none": lambda t, s, v, w: (0.0, 0.0)}
