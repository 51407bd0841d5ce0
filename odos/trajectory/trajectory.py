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

    def first_step_back(self) -> int | None:
        """The index of the first pose stamped before one already in the trajectory, or None
        when it is in time order (a pose log's readers read only that)."""
        if len(self.t) < 2:
            return None
        back = np.flatnonzero(self.t[1:] < np.maximum.accumulate(self.t)[:-1])
        return int(back[0]) + 1 if len(back) else None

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
