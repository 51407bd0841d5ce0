"""Offline replay: a whole wheel log through the live integrator (or its vectorised twin).

One implementation for ``odos replay``, the tests, the benchmarks and the MRCLAM table. The batch
engine is proven equal to the per-sample one (tests/unit/test_batch_equivalence.py) for every
rule it re-implements; ``auto`` picks it only for logs long enough to gain from it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable

from ..trajectory import Trajectory, WheelLog
from .batch import integrate_batch
from .parameters import KinematicsParameters, LocalisationParameters
from .wheel_odometry import integrate_samples

ENGINES = ("auto", "batch", "per-sample")
BATCH_ABOVE = 10_000  # samples; the auto engine uses the vectorised path for longer logs


#: How a log of velocity commands is read unless the user says otherwise: each command holds until
#: the next sample, and the robots' pauses between commands (up to 2 s in MRCLAM) are bridged.
COMMAND_LOG_DEFAULTS = {"localisation.speed_applies_to": "next_interval",
                        "localisation.max_gap": "2.0"}


def format_defaults(log: WheelLog) -> dict[str, str]:
    """The parameters a log's format implies (dotted keys -> values as text)."""
    return dict(COMMAND_LOG_DEFAULTS) if log.holds_commands else {}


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
    samples: Iterable = zip(log.t.tolist(), log.right.tolist(), log.left.tolist())
    if progress is not None:
        samples = progress(samples, len(log.t))
    return integrate_samples(samples, log.kind, localisation, kinematics)
