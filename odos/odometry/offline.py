"""Offline replay: a whole wheel log through the live integrator (or its vectorised twin).

One implementation for ``odos replay``, the tests, the benchmarks and the MRCLAM table. The batch
engine is proven equal to the per-sample one (tests/unit/test_batch_equivalence.py) for every
rule it re-implements; ``auto`` picks it only for logs long enough to gain from it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable

import numpy as np

from ..errors import OdosError
from ..trajectory import ImuLog, Trajectory, WheelLog
from .batch import integrate_batch
from .parameters import KinematicsParameters, LocalisationParameters
from .stamps import stray_runs
from .wheel_odometry import integrate_samples

ENGINES = ("auto", "batch", "per-sample")
BATCH_ABOVE = 10_000  # samples; the auto engine uses the vectorised path for longer logs


#: How a log of velocity commands is read unless the user says otherwise: each command holds until
#: the next sample, and the robots' pauses between commands (up to 2 s in MRCLAM) are bridged.
COMMAND_LOG_DEFAULTS = {
    "localisation.speed_applies_to": "next_interval",
    "localisation.max_gap": "2.0",
}


def format_defaults(log: WheelLog) -> dict[str, str]:
    """The parameters a log's format implies (dotted keys -> values as text)."""
    return dict(COMMAND_LOG_DEFAULTS) if log.holds_commands else {}


class EngineError(OdosError, ValueError):
    """A replay engine that does not exist, or cannot run this log."""


def choose_engine(samples: int, engine: str = "auto", gyro: bool = False) -> str:
    """The engine that runs: ``batch`` or ``per-sample`` (always, when a gyro is fused: the
    filter is sequential, and the per-sample engine is the live service's)."""
    if engine not in ENGINES:
        raise EngineError(f"engine: {engine!r} is not one of {', '.join(ENGINES)}")
    if gyro:
        if engine == "batch":
            raise EngineError(
                "engine: batch cannot fuse a gyro (localisation.imu_fusion = gyro); "
                "use auto or per-sample"
            )
        return "per-sample"
    if engine == "auto":
        return "batch" if samples > BATCH_ABOVE else "per-sample"
    return engine


def fuses_gyro(
    log: WheelLog, localisation: LocalisationParameters | None, imu: ImuLog | None = None
) -> bool:
    return (
        localisation is not None
        and localisation.imu_fusion == "gyro"
        and (imu or log.imu) is not None
    )


def without_stray_stamps(
    log: WheelLog, localisation: LocalisationParameters | None = None
) -> tuple[WheelLog, int, str]:
    """``log`` without its runs of samples stamped off their stream (the time policy's
    look-ahead for logs, odos.odometry.stamps.stray_runs), how many were left out and a line
    naming the first ("" if none). Replay and calibration both start here."""
    cfg = localisation or LocalisationParameters()
    runs = stray_runs(log.t, cfg.resync_samples)
    if not runs:
        return log, 0, ""
    keep = np.ones(len(log.t), dtype=bool)
    for start, stop in runs:
        keep[start:stop] = False
    stray = len(log.t) - int(keep.sum())
    first = runs[0][0]
    step = "" if first == 0 else f", {log.t[first] - log.t[first - 1]:+.3f} s after the one before"
    note = (
        f"{stray} samples stamped off their stream refused (the "
        f"first: sample {first + 1} at t = {log.t[first]:.6f} s{step}, the samples after it "
        f"back at {log.t[runs[0][1]]:.6f} s)"
    )
    stripped = dataclasses.replace(log, t=log.t[keep], right=log.right[keep], left=log.left[keep])
    return stripped, stray, note


def replay(
    log: WheelLog,
    localisation: LocalisationParameters | None = None,
    kinematics: KinematicsParameters | None = None,
    engine: str = "auto",
    progress: Callable[[Iterable, int], Iterable] | None = None,
    imu: ImuLog | None = None,
) -> Trajectory:
    """The pose after every accepted sample (references, integrated steps, skipped gaps);
    rejected samples are left out and counted in ``counters``. With imu_fusion = gyro, the
    gyro of ``imu`` (else the log's own gz column) is fused as the live service fuses it."""
    log, stray, note = without_stray_stamps(log, localisation)
    traj = _replay(log, localisation, kinematics, engine, progress, imu)
    if stray:
        traj.counters["rejected"] += stray
        traj.counters["stamp off its stream"] += stray
        traj.notes.append(note)
    return traj


def _replay(log, localisation, kinematics, engine, progress, imu) -> Trajectory:
    gyro = fuses_gyro(log, localisation, imu)
    if choose_engine(len(log.t), engine, gyro) == "batch":
        return integrate_batch(log.t, log.right, log.left, log.kind, localisation, kinematics)
    samples: Iterable = zip(log.t.tolist(), log.right.tolist(), log.left.tolist(), strict=False)
    if progress is not None:
        samples = progress(samples, len(log.t))
    gyro_samples = None
    if gyro:
        imu = imu or log.imu
        gyro_samples = zip(imu.t.tolist(), imu.gz.tolist(), strict=False)
    return integrate_samples(samples, log.kind, localisation, kinematics, gyro_samples)
