"""Bounded stores of the page's live data, and what is sent of them: a time series ring buffer
decimated to the pixels a plot has, and the path kept as numbered points so that a page gets
only what it has not seen. Pure (numpy), no middleware, no threads."""

from __future__ import annotations

import math

import numpy as np


class SeriesBuffer:
    """The newest ``capacity`` (t, value) samples of one series, in arrival order (a ring).
    ``capacity`` bounds the memory whatever the rate or the run's length: 10 minutes at 100 Hz
    is 60,000 samples, 0.96 MB."""

    def __init__(self, capacity: int = 60_000):
        if capacity < 2:
            raise ValueError(f"capacity {capacity}: at least 2")
        # written now, so the memory is taken at the start and never grows with the run
        self.t = np.full(capacity, np.nan)
        self.v = np.full(capacity, np.nan)
        self.capacity = capacity
        self.count = 0  # samples ever appended
        self.start = 0  # index of the oldest kept

    def __len__(self) -> int:
        return min(self.count, self.capacity)

    def append(self, t: float, value: float) -> None:
        i = self.count % self.capacity
        self.t[i], self.v[i] = t, value
        self.count += 1

    def last(self) -> tuple[float, float] | None:
        if not self.count:
            return None
        i = (self.count - 1) % self.capacity
        return float(self.t[i]), float(self.v[i])

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Every kept sample, oldest first (copies)."""
        n = len(self)
        if self.count <= self.capacity:
            return self.t[:n].copy(), self.v[:n].copy()
        i = self.count % self.capacity
        return np.concatenate((self.t[i:], self.t[:i])), np.concatenate((self.v[i:], self.v[:i]))

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """The samples with t0 <= t <= t1 (receipt times only grow, so the ring is sorted)."""
        t, v = self.arrays()
        lo, hi = np.searchsorted(t, t0, "left"), np.searchsorted(t, t1, "right")
        return t[lo:hi], v[lo:hi]


def decimate(
    t: np.ndarray, v: np.ndarray, t0: float, t1: float, buckets: int
) -> tuple[np.ndarray, np.ndarray]:
    """What a plot ``buckets`` pixels wide can show of (t, v) over [t0, t1]: per pixel column the
    first, lowest, highest and last sample, in time order (M4 aggregation, so every spike and the
    envelope stay exactly as drawn at full resolution). Series no longer than ``4 * buckets``
    come back whole. The newest sample is always kept, unchanged."""
    t, v = np.asarray(t, dtype=float), np.asarray(v, dtype=float)
    if buckets < 1:
        raise ValueError(f"buckets {buckets}: at least 1")
    if len(t) <= 4 * buckets or not t1 > t0:
        return t, v
    col = np.clip(((t - t0) / (t1 - t0) * buckets).astype(np.int64), 0, buckets - 1)
    keep = _m4(v, col)
    return t[keep], v[keep]


def decimate_aligned(
    t: np.ndarray, v: np.ndarray, bucket_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M4 over buckets fixed in absolute time (bucket k holds k * bucket_s <= t < (k + 1) *
    bucket_s), so a bucket that is complete never changes: a stream sends it once. Returns the
    kept (t, v) and each kept sample's bucket number."""
    t, v = np.asarray(t, dtype=float), np.asarray(v, dtype=float)
    if not bucket_s > 0:
        raise ValueError(f"bucket_s {bucket_s}: must be > 0")
    col = np.floor(t / bucket_s).astype(np.int64)
    if len(t) == 0:
        return t, v, col
    keep = _m4(v, col)
    return t[keep], v[keep], col[keep]


def _m4(v: np.ndarray, col: np.ndarray) -> np.ndarray:
    """Indices of the first, lowest, highest and last sample of each run of equal ``col``
    (``col`` non-decreasing), in order. O(n)."""
    starts = np.flatnonzero(np.r_[True, col[1:] != col[:-1]])
    ends = np.r_[starts[1:], len(v)] - 1
    run = np.cumsum(np.r_[False, col[1:] != col[:-1]])  # run number of each sample
    mins = _first_where(v == np.minimum.reduceat(v, starts)[run], run)
    maxs = _first_where(v == np.maximum.reduceat(v, starts)[run], run)
    return np.unique(np.concatenate((starts, ends, mins, maxs)))


def _first_where(mask: np.ndarray, run: np.ndarray) -> np.ndarray:
    """The first index of each run where ``mask`` holds."""
    hits = np.flatnonzero(mask)
    return hits[np.r_[True, run[hits][1:] != run[hits][:-1]]]


#: the most points a path keeps (the page holds at most as many: ``path_points`` in its config)
PATH_POINTS = 20_000


class PathTrack:
    """An XY path as numbered points, kept when the robot has moved ``min_step`` m since the
    last kept one. At ``capacity`` points every other one is
    dropped and the ``generation`` grows, which tells a page to take the path anew; otherwise a
    page asks for what follows the last point it has (``since``)."""

    def __init__(self, capacity: int = PATH_POINTS, min_step: float = 0.002):
        self.capacity = capacity
        self.min_step = min_step
        self.points: list[tuple[float, float]] = []
        self.first_seq = 0  # sequence number of points[0]
        self.generation = 0

    @property
    def next_seq(self) -> int:
        return self.first_seq + len(self.points)

    def add(self, x: float, y: float) -> bool:
        """Keep (x, y) if far enough from the last kept point; True when kept."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return False
        if self.points:
            lx, ly = self.points[-1]
            if math.hypot(x - lx, y - ly) < self.min_step:
                return False
        self.points.append((x, y))
        if len(self.points) > self.capacity:
            last = self.points[-1]
            self.points = self.points[::2]
            if self.points[-1] != last:
                self.points.append(last)
            self.first_seq = 0
            self.generation += 1
        return True

    def reset(self) -> None:
        """A new path (set_pose, a restarted source): pages take it anew."""
        self.points = []
        self.first_seq = 0
        self.generation += 1

    def since(self, generation: int, seq: int) -> tuple[bool, int, list[tuple[float, float]]]:
        """(whole, start sequence, points) a page that holds the path up to ``seq`` (exclusive)
        of ``generation`` still needs; whole is True when it must drop what it has."""
        if generation != self.generation or not self.first_seq <= seq <= self.next_seq:
            return True, self.first_seq, list(self.points)
        return False, seq, self.points[seq - self.first_seq :]
