"""Tick counters: the one place that knows how a counter of a fixed width wraps.

A counter of ``bits`` bits is two's complement: it runs from -2^(bits-1) to 2^(bits-1) - 1 and
then wraps. ``bits`` = 0 means it never wraps. Python ints (the live path) and numpy int64 arrays
(the vectorised replay) get the same answer at every width from 1 to 64: arrays are reduced by
sign extension in 64-bit two's complement, which cannot overflow (a modulo on int64 does at 63
and 64 bits).
"""

from __future__ import annotations

import numpy as np


def wrap_counter(value, bits: int):
    """``value`` as a counter of ``bits`` bits reports it (0 bits: unchanged)."""
    if not bits:
        return value
    if isinstance(value, (int, np.integer)):
        half = 1 << (bits - 1)
        return (int(value) + half) % (1 << bits) - half
    shift = np.uint64(64 - bits)
    u = np.asarray(value).astype(np.int64).view(np.uint64)
    return ((u << shift).view(np.int64) >> shift.astype(np.int64)).astype(np.int64)


def tick_difference(ticks, previous, bits: int):
    """Signed increment from ``previous`` to ``ticks`` of a counter that wraps at ``bits``:
    the shortest way round the counter, for ints or arrays alike."""
    if type(ticks) is int and type(previous) is int:  # the live path: plain ints, no numpy
        d = ticks - previous
        if not bits:
            return d
        half = 1 << (bits - 1)
        return (d + half) % (1 << bits) - half
    if isinstance(ticks, (int, np.integer)) and isinstance(previous, (int, np.integer)):
        return wrap_counter(int(ticks) - int(previous), bits)
    t = np.asarray(ticks).astype(np.int64).view(np.uint64)
    p = np.asarray(previous).astype(np.int64).view(np.uint64)
    d = (t - p).view(np.int64)  # modulo 2^64, which is exact for any width <= 64
    return wrap_counter(d, bits) if bits else d


def tick_increments(ticks: np.ndarray, bits: int) -> np.ndarray:
    """Successive signed increments of a column of counter readings (length n - 1)."""
    t = np.asarray(ticks).astype(np.int64)
    return tick_difference(t[1:], t[:-1], bits)
