"""A kinematic Puzzlebot: what its encoders report and where it really is.

The encoders measure the wheel angles exactly (up to tick quantisation); the ground moves under
each wheel by r_true * (dphi + slip), slip ~ N(0, k |dphi|) (rad^2 per rad, the noise model of
localisation). Systematic errors are true radii and separation that differ from the nominal.
Slip events (one wheel, a share of its rotation lost for a while) and a gyro (bias with a random
walk, white noise, scale error; each sample the mean rate over the interval before its stamp) are
optional.
Pure: no clock, no middleware; the bridge service steps it.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

import msgspec
import numpy as np

from ..odometry import (
    DiffDriveKinematics,
    KinematicsParameters,
    pose_increment,
    wrap_angle,
    wrap_counter,
)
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
    def __init__(
        self,
        kinematics: KinematicsParameters | None = None,
        parameters: SimulationParameters | None = None,
        t0: float = 0.0,
    ):
        kinematics = kinematics or KinematicsParameters()
        p = parameters or SimulationParameters()
        self.nominal = DiffDriveKinematics(kinematics)
        # the real robot: nominal geometry times its (unknown to odometry) systematic errors;
        # the configured multipliers are odometry's belief, not the robot's truth
        self.true = DiffDriveKinematics(
            msgspec.structs.replace(
                kinematics,
                wheel_separation=kinematics.wheel_separation * (1 + p.separation_error),
                wheel_separation_multiplier=1.0,
                left_wheel_radius_multiplier=1 + p.left_radius_error,
                right_wheel_radius_multiplier=1 + p.right_radius_error,
            )
        )
        self.ticks_per_revolution = kinematics.ticks_per_revolution
        self.counter_bits = kinematics.encoder_counter_bits
        self.noise = (p.noise_kr, p.noise_kl)
        self.rng = np.random.default_rng(p.seed)
        self.t = t0
        self.x = self.y = self.theta = 0.0  # true pose in odom, m and rad
        self.phi = [0.0, 0.0]  # true wheel angles since start, rad (right, left)
        self.initial_ticks = (p.initial_ticks_right, p.initial_ticks_left)
        self.parameters = p
        # separate generators: switching the gyro or the slips on leaves the wheel noise as is
        self.slip_rng = np.random.default_rng([p.seed, 2])
        self.gyro_rng = np.random.default_rng([p.seed, 1])
        self.slip_until = -math.inf  # s; while t < this, slip_wheel loses slip_fraction
        self.slip_wheel = 0
        self.slip_events = 0
        self.heading = 0.0  # true heading, unwrapped, rad
        self._heading_at: list[tuple[float, float]] = [(t0, 0.0)]  # (t, heading) of recent steps
        self.gyro_drift = 0.0  # rad/s, the bias's random-walk part
        self.started = t0  # s, the drive's start (set_time): gyro_bias_step_time counts from it
        self._next_gyro = t0 + (1.0 / p.imu_rate_hz if p.imu_rate_hz else math.inf)

    def step(self, dt: float, v: float, w: float) -> EncoderReading:
        """Drive for dt seconds at the commanded body velocity (m/s, rad/s)."""
        wr, wl = self.nominal.wheel_increment(v, w)  # the board's controller uses nominal values
        dphi = (wr * dt, wl * dt)
        slip = [
            self.rng.normal(0.0, math.sqrt(k * abs(d))) if k > 0 and d else 0.0
            for k, d in zip(self.noise, dphi, strict=False)
        ]
        p = self.parameters
        if p.slip_rate and self.t >= self.slip_until and self.slip_rng.random() < p.slip_rate * dt:
            self.slip_until = self.t + p.slip_duration
            self.slip_wheel = int(self.slip_rng.integers(2))
            self.slip_events += 1
        if self.t < self.slip_until:  # the wheel spins, the ground takes only part of it
            slip[self.slip_wheel] -= p.slip_fraction * dphi[self.slip_wheel]
        ds, dth = self.true.body_increment(dphi[0] + slip[0], dphi[1] + slip[1])
        dx, dy = pose_increment(self.theta, ds, dth, "exact")
        self.x += float(dx)
        self.y += float(dy)
        self.theta = float(wrap_angle(self.theta + dth))
        self.phi = [self.phi[0] + dphi[0], self.phi[1] + dphi[1]]
        self.t += dt
        self.heading += float(dth)
        self._heading_at.append((self.t, self.heading))
        return self.reading(dphi[0] / dt, dphi[1] / dt)

    def set_time(self, t: float) -> None:
        """Restart the clock at t (s) where the robot stands: the gyro's samples follow it."""
        self.t = self.started = t
        self._heading_at = [(t, self.heading)]
        rate = self.parameters.imu_rate_hz
        self._next_gyro = t + (1.0 / rate if rate else math.inf)

    def gyro_samples(self) -> list[tuple[float, float]]:
        """The gyro samples (stamp s, yaw rate rad/s) due up to now: each the mean true rate over
        the interval before its stamp, times (1 + gyro_scale_error), plus the bias (and
        gyro_bias_step from gyro_bias_step_time on) and its random walk, plus white noise. The
        stamps are the true time; gyro_clock_offset is the publisher's to add."""
        p = self.parameters
        if not p.imu_rate_hz:
            return []
        period = 1.0 / p.imu_rate_hz
        out = []
        while self._next_gyro <= self.t + 1e-12:
            t = self._next_gyro
            rate = (self._heading_when(t) - self._heading_when(t - period)) / period
            self.gyro_drift += p.gyro_bias_random_walk * math.sqrt(period) * self.gyro_rng.normal()
            noise = p.gyro_noise_density * math.sqrt(p.imu_rate_hz) * self.gyro_rng.normal()
            bias = p.gyro_bias + self.gyro_drift
            if p.gyro_bias_step and t - self.started >= p.gyro_bias_step_time:
                bias += p.gyro_bias_step
            out.append((t, (1 + p.gyro_scale_error) * rate + bias + noise))
            self._next_gyro = t + period
        while len(self._heading_at) > 2 and self._heading_at[1][0] < self.t - 2 * period - 0.1:
            self._heading_at.pop(0)
        return out

    def _heading_when(self, t: float) -> float:
        """The true heading at t, linear within a step (the rate is constant over a step)."""
        h = self._heading_at
        i = bisect.bisect_left(h, t, key=lambda e: e[0])
        if i == 0:
            return h[0][1]
        if i == len(h):
            return h[-1][1]
        (ta, ha), (tb, hb) = h[i - 1], h[i]
        return ha + (hb - ha) * (t - ta) / (tb - ta)

    def reading(self, right_speed: float = 0.0, left_speed: float = 0.0) -> EncoderReading:
        """What the encoders report now."""
        scale = self.ticks_per_revolution / (2 * math.pi)
        ticks = [
            math.floor(p * scale) + t0 for p, t0 in zip(self.phi, self.initial_ticks, strict=False)
        ]
        return EncoderReading(
            t=self.t,
            right_angle=ticks[0] / scale,
            left_angle=ticks[1] / scale,
            right_speed=right_speed,
            left_speed=left_speed,
            right_ticks=wrap_counter(ticks[0], self.counter_bits),
            left_ticks=wrap_counter(ticks[1], self.counter_bits),
        )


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


PATHS = {
    "square": square_path,
    "circle": circle_path,
    "umbmark": umbmark_path,
    "none": lambda t, s, v, w: (0.0, 0.0),
}


def simulate_log(
    seconds: float,
    parameters: SimulationParameters | None = None,
    path="square",
    kinematics: KinematicsParameters | None = None,
):
    """An offline run at ``rate_hz`` of a built-in path (its name) or of ``path(t, side, v, w)
    -> (v m/s, w rad/s)``: (wheel log of ticks, gyro log or None, true trajectory with the
    heading unwrapped, the simulator). What tests and benchmarks replay."""
    from ..trajectory import ImuLog, Trajectory, WheelLog

    p = parameters or SimulationParameters()
    sim = PuzzlebotSim(kinematics, p)
    dt = 1.0 / p.rate_hz
    drive = PATHS[path] if isinstance(path, str) else path
    rows, truth, gyro = [sim.reading()], [(sim.t, 0.0, 0.0, 0.0)], []
    for _ in range(int(round(seconds * p.rate_hz))):
        v, w = drive(sim.t, p.square_side, p.linear_speed, p.angular_speed)
        rows.append(sim.step(dt, v, w))
        truth.append((sim.t, sim.x, sim.y, sim.heading))
        gyro += sim.gyro_samples()
    log = WheelLog(
        "ticks",
        np.array([r.t for r in rows]),
        np.array([r.right_ticks for r in rows], dtype=np.int64),
        np.array([r.left_ticks for r in rows], dtype=np.int64),
    )
    gyro = [(t + p.gyro_clock_offset, gz) for t, gz in gyro]  # the gyro's own clock
    imu = ImuLog(*(np.array(c) for c in zip(*gyro, strict=False))) if gyro else None
    return log, imu, Trajectory(*(np.array(c) for c in zip(*truth, strict=False))), sim


def simulate_batch(
    seconds: float,
    parameters: SimulationParameters | None = None,
    path="square",
    kinematics: KinematicsParameters | None = None,
):
    """:func:`simulate_log`'s wheels and truth, vectorised (no gyro, no slip events): the
    commanded wheel rotations through the nominal inverse kinematics, slip ~ N(0, k |dphi|) on
    each, the true pose by the batch engine from the slipped rotations and the true geometry,
    the ticks floored from the commanded rotations, the wheel stamps ``wheel_clock_offset``
    behind the truth's. Thousands of runs for coverage tests: (wheel log, true trajectory)."""
    from ..odometry import integrate_batch
    from ..trajectory import Trajectory, WheelLog

    p = parameters or SimulationParameters()
    kinematics = kinematics or KinematicsParameters()
    sim = PuzzlebotSim(kinematics, p)  # its nominal and true models, nothing stepped
    n = int(round(seconds * p.rate_hz))
    dt = 1.0 / p.rate_hz
    t = np.arange(n + 1) * dt
    drive = PATHS[path] if isinstance(path, str) else path
    cmd = np.array([drive(tk, p.square_side, p.linear_speed, p.angular_speed) for tk in t[:-1]])
    wr, wl = sim.nominal.wheel_increment(cmd[:, 0], cmd[:, 1])
    dphi = np.column_stack([wr * dt, wl * dt])
    noise = np.array(sim.noise)
    slip = sim.rng.normal(0.0, 1.0, dphi.shape) * np.sqrt(noise * np.abs(dphi))
    angles = np.vstack([[0.0, 0.0], np.cumsum(dphi + slip, axis=0)])
    true_kin = sim.true.parameters
    truth = integrate_batch(t, angles[:, 0], angles[:, 1], "angles", None, true_kin)
    heading = np.concatenate([[0.0], np.cumsum(np.diff(np.unwrap(truth.theta)))])
    scale = sim.ticks_per_revolution / (2 * math.pi)
    ticks = np.floor(np.vstack([[0.0, 0.0], np.cumsum(dphi, axis=0)]) * scale).astype(np.int64)
    log = WheelLog("ticks", t - p.wheel_clock_offset, ticks[:, 0], ticks[:, 1])
    return log, Trajectory(t, truth.x, truth.y, heading)
