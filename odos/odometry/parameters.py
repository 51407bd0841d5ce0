"""The one declaration of the kinematic and localisation parameters.

Like diff_drive_controller's parameter file, this says what can be set, its type, its default,
its valid range and what it means; the config loader builds TOML, environment variables and flags
from it, and the integrator reads these Structs directly (no copy of the defaults anywhere).
Names follow diff_drive_controller where it has one.

Constructing a Struct in code does not check the ranges (msgspec validates on decode);
:func:`checked` does, and the config loader always goes through it.
"""

from __future__ import annotations

import math
import os
import re
from typing import Annotated, Literal, TypeVar

import msgspec
from msgspec import Meta, field

#: m: no robot drives further from its odom origin; a pose beyond (a set_pose in millimetres,
#: 1e300) is refused wherever a pose comes in: the configuration, set_pose, the state file
MAX_POSITION_M = 1e7

NAMESPACE_PATTERN = r"^[A-Za-z0-9_\-]+(/[A-Za-z0-9_\-]+)*$"
#: A namespace, or a range of them: ``robot{1..200}`` is robot1, robot2, ... robot200.
NAMESPACE_RANGE_PATTERN = r"^([A-Za-z0-9_\-]|/(?!/)|\{\d{1,5}\.\.\d{1,5}\})+$"
_RANGE = re.compile(r"\{(\d+)\.\.(\d+)\}")
MAX_ROBOTS = 10_000


def expand_namespaces(names: list[str]) -> list[str]:
    """``robot{1..3}`` -> robot1, robot2, robot3 (one range per name; other names as they
    are), in order, each once. Raises ValueError naming the entry that is not a fleet."""
    out: list[str] = []
    for name in names:
        ranges = _RANGE.findall(name)
        if len(ranges) > 1:
            raise ValueError(f"localisation.namespaces: {name!r} has more than one range")
        if ranges:
            lo, hi = (int(v) for v in ranges[0])
            if hi < lo:
                raise ValueError(f"localisation.namespaces: {name!r} counts down ({lo} > {hi})")
            out.extend(_RANGE.sub(str(i), name, count=1) for i in range(lo, hi + 1))
        else:
            out.append(name)
        if len(out) > MAX_ROBOTS:
            raise ValueError(f"localisation.namespaces: more than {MAX_ROBOTS} robots")
    for name in out:
        if not re.match(NAMESPACE_PATTERN, name):
            raise ValueError(f"localisation.namespaces: {name!r} is not a namespace")
    if len(set(out)) != len(out):
        twice = sorted({n for n in out if out.count(n) > 1})[:3]
        raise ValueError(f"localisation.namespaces: {', '.join(twice)} given twice")
    return out


def described(text: str, **constraints) -> Meta:
    """A constraint with its description (shown by --help and `odos config show`)."""
    return Meta(description=text, **constraints)


class Section(msgspec.Struct, kw_only=True, forbid_unknown_fields=True):
    """One TOML table of the configuration."""


S = TypeVar("S", bound=Section)


def checked(cls: type[S], **values) -> S:
    """A section built from keyword values, with every declared range checked."""
    return msgspec.convert(values, cls, strict=False)


#: m; no differential-drive robot odos is for has wheels or a track this large or small: a
#: value beyond is a unit error (a Puzzlebot's 50.5 mm radius given as 50.5), refused before
#: anything starts
MIN_WHEEL_RADIUS_M, MAX_WHEEL_RADIUS_M = 0.001, 5.0
MIN_WHEEL_SEPARATION_M, MAX_WHEEL_SEPARATION_M = 0.01, 20.0
#: a calibration factor corrects a few per cent (tyre wear, a load, the contact points); one
#: outside [MIN, MAX] is a failed fit or another robot's file, never a correction
MIN_MULTIPLIER, MAX_MULTIPLIER = 0.5, 2.0
_MULTIPLIER = described(
    f"calibration factor, {MIN_MULTIPLIER:g} to {MAX_MULTIPLIER:g}",
    ge=MIN_MULTIPLIER,
    le=MAX_MULTIPLIER,
)


class KinematicsParameters(Section):
    """The differential-drive model, shared by localisation, joint_states and the simulator."""

    wheel_radius: Annotated[
        float,
        described(
            "nominal wheel radius, m (1 mm to 5 m: a larger one is millimetres given for metres)",
            ge=MIN_WHEEL_RADIUS_M,
            le=MAX_WHEEL_RADIUS_M,
        ),
    ] = 0.05
    wheel_separation: Annotated[
        float,
        described(
            "distance between the wheel contact points, m (1 cm to 20 m: beyond is a unit error)",
            ge=MIN_WHEEL_SEPARATION_M,
            le=MAX_WHEEL_SEPARATION_M,
        ),
    ] = 0.19
    left_wheel_radius_multiplier: Annotated[float, _MULTIPLIER] = 1.0
    right_wheel_radius_multiplier: Annotated[float, _MULTIPLIER] = 1.0
    wheel_separation_multiplier: Annotated[float, _MULTIPLIER] = 1.0
    ticks_per_revolution: Annotated[
        float,
        described(
            "encoder ticks per wheel revolution: gear ratio x encoder counts per motor revolution "
            "x quadrature factor (a real number: a 43.7:1 gearbox on a 64-count encoder is "
            "2796.8; the Puzzlebot's 34:1 on 48 counts is 1632)",
            gt=0.0,
        ),
    ] = 1632.0
    encoder_counter_bits: Annotated[
        int, described("width of the tick counter, which wraps; 0 = never wraps", ge=0, le=64)
    ] = 32
    max_wheel_speed: Annotated[
        float,
        described(
            "a wheel reported faster than this is a glitch, not motion, rad/s (2.5 m/s at r = "
            "0.05 m: far beyond any Puzzlebot motor)",
            gt=0.0,
        ),
    ] = 50.0


class LocalisationParameters(Section):
    initial_x: Annotated[
        float, described("initial pose x, m", ge=-MAX_POSITION_M, le=MAX_POSITION_M)
    ] = 0.0
    initial_y: Annotated[
        float, described("initial pose y, m", ge=-MAX_POSITION_M, le=MAX_POSITION_M)
    ] = 0.0
    initial_yaw: Annotated[float, described("initial pose yaw, rad")] = 0.0
    integration_method: Annotated[
        Literal["exact", "rk2", "euler"],
        described("exact: arc; rk2: midpoint heading; euler: the course's formula"),
    ] = "exact"
    input: Annotated[
        Literal["auto", "ticks", "angles", "speeds"],
        described("which encoder reading to integrate; auto: ticks, else angles, else speeds"),
    ] = "auto"
    kr: Annotated[
        float,
        described(
            "right wheel noise: variance of the angle increment per rad turned, rad^2/rad", ge=0.0
        ),
    ] = 1e-3
    kl: Annotated[
        float,
        described(
            "left wheel noise: variance of the angle increment per rad turned, rad^2/rad", ge=0.0
        ),
    ] = 1e-3
    max_gap: Annotated[
        float,
        described(
            "a longer interval between samples is reported (and, with speeds, not bridged), s",
            gt=0.0,
        ),
    ] = 0.5
    min_dt: Annotated[float, described("a shorter interval is rejected, s", ge=0.0)] = 1e-4
    time_jump_reset: Annotated[
        float,
        described(
            "a stamp this far behind the last one resets the state (a replay restarted), s", gt=0.0
        ),
    ] = 1.0
    speed_applies_to: Annotated[
        Literal["previous_interval", "next_interval"],
        described(
            "a speed sample is the mean over the interval before its stamp (encoders) "
            "or a command held until the next sample (logs of commands)"
        ),
    ] = "previous_interval"
    wheel_angle_wrap: Annotated[
        bool, described("wheel angles are reported wrapped to [-pi, pi]; unwrap them")
    ] = False
    time_offset: Annotated[
        float,
        described(
            "added to every wheel stamp before it is integrated, s: the lag of the wheels' clock "
            "behind the pose reference's, as odos calibrate finds it",
            ge=-10.0,
            le=10.0,
        ),
    ] = 0.0
    linear_scale: Annotated[
        float,
        described(
            "body-twist logs: v is taken as linear_scale * v + linear_bias "
            "(found by odos calibrate)",
            gt=0.0,
        ),
    ] = 1.0
    linear_bias: Annotated[float, described("m/s; see linear_scale")] = 0.0
    angular_scale: Annotated[
        float, described("body-twist logs: w is taken as angular_scale * w + angular_bias", gt=0.0)
    ] = 1.0
    angular_bias: Annotated[float, described("rad/s; see angular_scale")] = 0.0
    state_file: Annotated[
        str,
        described(
            "where localisation keeps its state (pose, covariance, encoder reference), so a "
            "restarted process continues from the pose it had; empty: not kept"
        ),
    ] = ""
    clock_tolerance: Annotated[
        float,
        described(
            "live: a wheel stamp whose offset from the receipt time differs from the stream's by "
            "more than this is refused, not taken as time, s",
            gt=0.0,
        ),
    ] = 1.0
    resync_samples: Annotated[
        int,
        described(
            "this many consecutive samples that agree with each other but not with the stream "
            "(a restarted source, a new clock) become the new reference; the pose is kept",
            ge=2,
            le=1000,
        ),
    ] = 5
    velocity_rolling_window_size: Annotated[
        int, described("samples averaged in the published twist only (never the pose)", ge=1)
    ] = 1
    imu_fusion: Annotated[
        Literal["off", "gyro"],
        described(
            "gyro: fuse the yaw rate of {ns}/imu with the wheels (a Kalman filter of heading and "
            "gyro bias, with a chi-square gate that rejects wheel slip)"
        ),
    ] = "off"
    gyro_noise_density: Annotated[
        float,
        described("gyro white noise, rad/s/sqrt(Hz) (the datasheet's rate noise density)", gt=0.0),
    ] = 2e-4
    gyro_bias_random_walk: Annotated[
        float, described("how fast the gyro bias wanders, rad/s/sqrt(s)", gt=0.0)
    ] = 2e-5
    gyro_bias_initial_std: Annotated[
        float, described("prior uncertainty of the gyro bias, rad/s (0.02 = 1.1 deg/s)", gt=0.0)
    ] = 0.02
    gyro_scale: Annotated[
        float,
        described(
            "the gyro reads gyro_scale * rate + gyro_bias (odos calibrate finds both; the filter "
            "tracks the bias from there)",
            gt=0.5,
            lt=2.0,
        ),
    ] = 1.0
    gyro_bias: Annotated[float, described("rad/s; see gyro_scale")] = 0.0
    gyro_scale_std: Annotated[
        float,
        described(
            "how far gyro_scale may be off, relative (0.03: an uncalibrated MEMS gyro); 0 once "
            "odos calibrate has found it",
            ge=0.0,
            le=0.5,
        ),
    ] = 0.03
    slip_gate: Annotated[
        float,
        described(
            "a wheel heading increment whose squared innovation exceeds this many variances is "
            "slip: the gyro alone moves the heading (chi-square, 1 DOF; 9 = 3 sigma)",
            gt=0.0,
        ),
    ] = 9.0
    imu_max_delay: Annotated[
        float,
        described(
            "a wheel sample waits at most this long (by stamps) for the gyro to cover it, s",
            gt=0.0,
            le=5.0,
        ),
    ] = 0.1
    max_gyro_rate: Annotated[
        float,
        described(
            "a yaw rate beyond this is a glitch, rad/s (a Puzzlebot turns at most ~10 rad/s)",
            gt=0.0,
        ),
    ] = 35.0
    namespaces: Annotated[
        list[Annotated[str, Meta(pattern=NAMESPACE_RANGE_PATTERN)]],
        described(
            "robots this one process localises (each with its own keys, frames and state); "
            "robot{1..200} names 200 of them; empty: the one robot of ns"
        ),
    ] = field(default_factory=list)
    robots_per_process: Annotated[
        int,
        described(
            "a fleet of namespaces is split into localisation processes of this many robots "
            "(odos up starts them); 0: chosen from the fleet and the cores (processes of 25, "
            "up to four a core, then fuller, at most 100: one Python process saturates near 100)",
            ge=0,
        ),
    ] = 0
    fleet_batch_period: Annotated[
        float,
        described(
            "s; a process localising several robots takes their queued wheel samples every "
            "this often, all at once (less CPU per sample, up to this much more latency); 0: a "
            "callback per sample",
            ge=0.0,
            le=0.05,
        ),
    ] = 0.002

    def __post_init__(self) -> None:
        expand_namespaces(self.namespaces)  # a bad range stops the program, naming the entry
        if self.min_dt >= self.max_gap:  # every interval would be refused: no odom, ever
            raise ValueError(
                f"localisation.min_dt: {self.min_dt!r} s is not below localisation.max_gap "
                f"({self.max_gap!r} s): every interval would be refused"
            )

    @property
    def robots(self) -> list[str]:
        """The namespaces with their ranges expanded."""
        return expand_namespaces(self.namespaces)

    def fleet_processes(self, cores: int | None = None) -> list[list[str]]:
        """The robots split into processes of robots_per_process, or of the size chosen from
        the fleet and ``cores`` (default: this machine's; see robots_per_process_for); empty:
        no fleet."""
        robots = self.robots
        k = self.robots_per_process or robots_per_process_for(len(robots), cores)
        return [robots[a : a + k] for a in range(0, len(robots), k)]

    @property
    def initial_pose(self) -> tuple[float, float, float]:
        """(x m, y m, yaw rad)."""
        return self.initial_x, self.initial_y, self.initial_yaw


#: Fleet processes: one Python thread takes every sample of a process's robots, so with more
#: robots each sample waits behind more others. 100 robots on 2 cores, one run
#: (`bench.scale --robots 100 --robots-per-process 25,50 --repeat 2`): 4 processes of 25 p99
#: 12-26 ms, 2 of 50 p99 115-132 ms, the same CPU per sample (87-94 us), no loss in either; 200
#: robots: 8 of 25 lost 15 %, 2 of 100 68-82 %. So processes of 25, up to PROCESSES_PER_CORE a
#: core; a larger fleet fills them up to 100 (one Python process saturates near 100 robots at
#: 100 Hz), then more processes.
MIN_ROBOTS_PER_PROCESS = 25
MAX_ROBOTS_PER_PROCESS = 100
PROCESSES_PER_CORE = 4


def robots_per_process_for(robots: int, cores: int | None = None) -> int:
    """robots_per_process = 0: processes of MIN_ROBOTS_PER_PROCESS robots, at most
    PROCESSES_PER_CORE per core (``cores``, default this machine's), a larger fleet's fuller,
    each at most MAX_ROBOTS_PER_PROCESS."""
    cores = cores or os.cpu_count() or 1
    wanted = math.ceil(robots / MIN_ROBOTS_PER_PROCESS)
    processes = max(1, min(PROCESSES_PER_CORE * cores, wanted))
    return max(1, min(math.ceil(robots / processes), MAX_ROBOTS_PER_PROCESS))
