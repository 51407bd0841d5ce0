"""The one time policy of odos, for every stream of stamped samples (wheels, gyro, the ROS 2 wheel
topics, odom and joint states into tf_tree, joint_states' encoders). No middleware here.

A stream's stamps are its own clock. One sample must never become a reference that later genuine
samples have to beat, so no single stamp moves a stream's clock far:

- **Receipt time known** (live): a stamp is time only if its offset from the receipt time stays
  within ``tolerance`` of the stream's offset (learnt from the first sample, following slow
  drift). A stamp off by more (0, -2^31, a day ahead, a stale sample replayed) is refused.
- **Small step back** (a duplicate, a sample out of order, less than ``jump`` behind the last):
  refused and counted; nothing else changes.
- **Large jump** (more than ``jump`` behind the last, or, without receipt time, more than
  ``jump_ahead`` ahead of it): refused, unless ``resync_samples`` consecutive refused samples
  agree with each other (stamps increasing, within ``max_gap`` of each other, the same offset
  from the receipt time): that is a restarted source or a new clock, and the stream
  resynchronises to it (the caller takes the last of them as its new reference).

The caller keeps its own reading; :meth:`StreamClock.check` only says what a stamp means.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

OK, REFUSED, RESYNC = "ok", "refused", "resync"


@dataclass(frozen=True)
class Verdict:
    kind: str  # ok, refused or resync
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.kind == OK


class StreamClock:
    """The clock of one stream: its last accepted stamp, its offset from the receipt time and
    the candidates of a new clock (all in seconds)."""

    def __init__(
        self,
        tolerance: float = 1.0,
        resync_samples: int = 5,
        jump: float = 1.0,
        max_gap: float = 0.5,
        jump_ahead: float = math.inf,
        name: str = "stamp",
    ):
        self.tolerance, self.resync_samples, self.jump = tolerance, resync_samples, jump
        self.max_gap, self.jump_ahead, self.name = max_gap, jump_ahead, name
        self.counters: Counter[str] = Counter()
        self.reset()

    def reset(self) -> None:
        self.last: float | None = None
        self.offset: float | None = None  # stamp minus receipt time, s
        self._candidates: list[tuple[float, float | None]] = []

    def check(self, t: float, received: float | None = None) -> Verdict:
        """What the stamp ``t`` means; an ok or resync verdict makes it the stream's last."""
        if not isinstance(t, (int, float)) or not math.isfinite(t):
            return self._refuse(f"{self.name} is not finite: {t!r}", "not finite")
        offset = None if received is None else t - received
        if offset is not None and self.offset is not None:
            off = offset - self.offset
            if abs(off) > self.tolerance:
                return self._candidate(
                    t,
                    offset,
                    f"{self.name} {t:.3f} s is {off:+.3f} s off the stream's clock "
                    f"(clock_tolerance {self.tolerance:g} s)",
                )
        if self.last is not None:
            dt = t - self.last
            if dt < -self.jump:
                return self._candidate(t, offset, f"time jumped back by {-dt:.3f} s")
            if dt == 0:
                return self._refuse("duplicate stamp", "duplicate")
            if dt < 0:
                return self._refuse(f"out-of-order stamp ({dt:.6f} s behind)", "step back")
            if offset is None and dt > self.jump_ahead:
                return self._candidate(
                    t,
                    offset,
                    f"{self.name} jumped ahead by {dt:.3f} s (beyond {self.jump_ahead:g} s)",
                )
        self._accept(t, offset)
        return Verdict(OK)

    def _accept(self, t: float, offset: float | None) -> None:
        self.last = float(t)
        self._candidates.clear()
        if offset is not None:
            # follow slow drift; one sample moves the offset by 1 % of its deviation at most
            self.offset = (
                offset if self.offset is None else self.offset + 0.01 * (offset - self.offset)
            )

    def _refuse(self, reason: str, kind: str) -> Verdict:
        self.counters[kind] += 1
        return Verdict(REFUSED, reason)

    def _candidate(self, t: float, offset: float | None, reason: str) -> Verdict:
        c = self._candidates
        if (
            c
            and 0 < t - c[-1][0] <= self.max_gap
            and (offset is None or c[-1][1] is None or abs(offset - c[-1][1]) <= self.tolerance)
        ):
            c.append((t, offset))
        else:
            c[:] = [(t, offset)]
        if len(c) < self.resync_samples:
            return self._refuse(reason, "clock jump")
        c.clear()
        self.counters["resynchronised"] += 1
        self.last = float(t)
        if offset is not None:
            self.offset = offset
        return Verdict(RESYNC, f"resynchronised to a new stream ({reason})")
