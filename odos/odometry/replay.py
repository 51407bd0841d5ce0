"""Offline replay: a whole wheel log through the live integrator (or its vectorised twin).

One implementation for ``odos replay``, the tests, the benchmarks and the MRCLAM table. The batch
engine is proven equal to the per-sample one (tests/unit/test_batch_equivalence.py) for every
rule it re-implements; ``auto`` picks it only for logs long enough to gain from it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np

from ..trajectory import Trajectory, WheelLog
from .batch import integrate_batch
from .parameters import KinematicsParameters, LocalisationParameters
from .wheel_odometry import STATUS_CODE, Status, WheelOdometry

ENGINES = ("auto", "batch", "per-sample")
BATCH_ABOVE = 10_000  # samples; the auto engine uses the vectorised path for longer logs


def choose_engine(samples: int, engine: str = "auto") -> str:
    """The engine that runs: ``batch`` or ``per-sample``."""
    if engine not in ENGINES:
        raise ValueError(f"engine: {engine!r} is not one of {', '.join(ENGINES)}")
    if engine == "auto":
        return "batch" if samples > BATCH_ABOVE else "per-sample"
    return engine


def replay(log: WheelLog, localisation: LocalisationParameters | None = None,
           kinematics: KinematicsParameters | None = None, engine: str = "auto",
           progress: Callable[[Iterable, int], Iterable] | None = None) -> Trajectory:
    """The pose after every accepted sample (references, integrated steps, skipped gaps);
    rejected samples are left out and counted in ``counters``."""
    if choose_engine(len(log.t), engine) == "batch":
        return integrate_batch(log.t, log.right, log.left, log.kind, localisation, kinematics)
    odo = WheelOdometry(localisation, kinematics)
    update = {"ticks": odo.update_ticks, "angles": odo.update_angles, "speeds": odo.update_speeds,
              "twist": odo.update_twist}[log.kind]
    rows = []
    cast = int if log.kind == "ticks" else float
    samples: Iterable = zip(log.t.tolist(), log.right.tolist(), log.left.tolist())
    if progress is not None:
        samples = progress(samples, len(log.t))
    for t, a, b in samples:
        u = update(t, cast(a), cast(b))
        if u.status is not Status.REJECTED:
            rows.append((t, odo.x, odo.y, odo.theta, odo.v, odo.w, odo.cov, STATUS_CODE[u.status]))
    if not rows:
        return Trajectory.concatenate([], odo.counters)
    cols = list(zip(*rows))
    return Trajectory(*(np.array(c) for c in cols[:6]), np.array(cols[6]),
                      np.array(cols[7], dtype=np.uint8), odo.counters)
