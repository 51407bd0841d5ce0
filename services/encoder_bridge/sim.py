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

from ..odometry import DiffDriveKinematics, pose_increment, wrap_angle


@dataclass
class EncoderReading:
    t: float  # s
    right_angle: float  # rad, cumulative, as the encoder knows it (quantised to ticks)
    left_angle: float
    right_speed: float  # rad/s, mean over the last step
    left_speed: float
    right_ticks: int  # raw counter (wraps at the counter width)
    left_ticks: int


def wrap_counter(value: int, bits: int) -> int:
    """A counter of ``bits`` bits, two's complement; 0 bits: no wrap."""
    if not bits:
        return value
    half = 1 << (bits - 1)
    return (value + half) % (1 << bits) - half


class PuzzlebotSim:
    def __init__(self, nominal: DiffDriveKinematics, ticks_per_revolution: int = 1632,
                 counter_bits: int = 32, noise_kr: float = 1e-4, noise_kl: float = 1e-4,
                 seed: int = 1, right_radius_error: float = 0.0, left_radius_error: float = 0.0,
                 separation_error: float = 0.0, initial_ticks: tuple[int, int] = (0, 0),
                 t0: float = 0.0):
        self.nominal = nominal
        self.true = DiffDriveKinematics(
            nominal.wheel_radius, nominal.wheel_separation * (1 + separation_error),
            left_wheel_radius_multiplier=1 + left_radius_error,
            right_wheel_radius_multiplier=1 + right_radius_error)
        self.ticks_per_revolution = ticks_per_revolution
        self.counter_bits = counter_bits
        self.noise = (noise_kr, noise_kl)
        self.rng = np.random.default_rng(seed)
        self.t = t0
        self.x = self.y = self.theta = 0.0  # true pose in odom, m and rad
        self.phi = [0.0, 0.0]  # true wheel angles since start, rad (right, left)
        self.initial_ticks = initial_ticks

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


PATHS = {"square": square_path, "circle": circle_path, "none": lambda t, s, v, w: (0.0, 0.0)}
