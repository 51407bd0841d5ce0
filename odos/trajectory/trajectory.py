"""The one pose-track type of odos: an estimate, a ground truth, a recording or a plot series."""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace

import numpy as np

#: The per-row columns a Trajectory may carry besides the pose (None where it has none).
OPTIONAL_COLUMNS = ("v", "w", "cov", "status")


@dataclass
class Trajectory:
    """Planar poses over time: t (s), x, y (m), theta (rad); optionally v (m/s), w (rad/s),
    cov (n, 3, 3) over (x, y, theta), and status (the integrator's per-row codes, uint8).
    ``counters`` are what produced it reported (rejected, gaps, resets, ...); ``name`` labels it
    in plots and tables."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    v: np.ndarray | None = None
    w: np.ndarray | None = None
    cov: np.ndarray | None = None
    status: np.ndarray | None = None
    counters: Counter = field(default_factory=Counter)
    name: str = ""
    #: one line per kind of sample refused before integration, naming the first (odos replay
    #: prints them)
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t)

    def select(self, index) -> Trajectory:
        """The rows at ``index`` (a slice, a mask or indices), every column alike."""
        columns = {
            c: None if getattr(self, c) is None else getattr(self, c)[index]
            for c in ("t", "x", "y", "theta", *OPTIONAL_COLUMNS)
        }
        return replace(self, **columns)

    def in_time_order(self) -> tuple[Trajectory, int]:
        """The rows stamped after every row before them, and how many were left out: a pose
        log is in time order (its readers refuse one that is not). A run of samples on an
        earlier clock that a replay took as a restarted source has poses stamped before those
        already integrated; in a file they read as the robot going back in time."""
        if len(self.t) < 2:
            return self, 0
        before = np.maximum.accumulate(self.t)[:-1]
        keep = np.concatenate(([True], self.t[1:] > before))
        left_out = int(len(keep) - np.count_nonzero(keep))
        return (self.select(keep) if left_out else self), left_out

    @staticmethod
    def concatenate(parts: list[Trajectory], counters: Counter | None = None) -> Trajectory:
        """Rows of every part in order (parts must carry the same columns)."""
        counters = Counter() if counters is None else counters
        if not parts:
            e = np.empty(0)
            return Trajectory(
                e, e, e, e, e, e, np.empty((0, 3, 3)), np.empty(0, dtype=np.uint8), counters
            )
        columns = {}
        for c in ("t", "x", "y", "theta", *OPTIONAL_COLUMNS):
            values = [getattr(p, c) for p in parts]
            columns[c] = None if any(v is None for v in values) else np.concatenate(values)
        return Trajectory(**columns, counters=counters, name=parts[0].name)
