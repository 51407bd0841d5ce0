"""Right and left wheel speeds arrive on two topics; integrating one side's new value with the
other's old one puts centimetres of lateral error into a few seconds of driving. WheelPairer
joins them by stamp: a right and a left within ``window`` of each other are one sample, stamped
with the later of the two. Arrival order does not matter (a router may deliver a burst of one
topic before the other); what cannot be paired is counted, never integrated half-updated.

Each side's stamps go through the time policy (odos.odometry.stamps) against the receipt time:
one pair stamped a day ahead is refused, never the "last pair" every genuine sample must beat."""

from __future__ import annotations

import bisect
import math
from collections import Counter
from dataclasses import dataclass

from ..odometry.stamps import RESYNC, StreamClock

#: A pending sample this far behind the newest stamp of either side will never be paired.
HORIZON_NS = 500_000_000
MAX_PENDING = 256  # per side; a silent partner cannot make the queue grow without bound


@dataclass(frozen=True)
class WheelPair:
    stamp_ns: int
    right_speed: float  # rad/s
    left_speed: float  # rad/s


class PairingError(ValueError):
    """A wheel speed that cannot be used; the message names the side, the field and the value."""


class WheelPairer:
    def __init__(
        self,
        window_s: float,
        clock_tolerance: float = 1.0,
        resync_samples: int = 5,
        time_jump_reset: float = 1.0,
    ):
        self.window_ns = round(window_s * 1e9)
        #: each topic's clock, checked against the receipt time (localisation's parameters)
        self.clocks = {
            side: StreamClock(
                clock_tolerance,
                resync_samples,
                time_jump_reset,
                max_gap=HORIZON_NS / 1e9,
                name=f"{side} wheel stamp",
            )
            for side in ("right", "left")
        }
        self.pending: dict[str, list[tuple[int, float]]] = {"right": [], "left": []}
        self.last_pair_ns: int | None = None
        self.newest_ns: int | None = None
        self.counters: Counter[str] = Counter()
        self.dropped: list[str] = []  # sides of samples dropped unpaired, until take_dropped()

    def take_dropped(self) -> list[str]:
        """The sides ('right', 'left') of the samples dropped unpaired since the last call."""
        if not self.dropped:  # the usual call: nothing lost, no list made
            return []
        out, self.dropped = self.dropped, []
        return out

    def add(
        self, side: str, stamp_ns: int, speed: float, received: float | None = None
    ) -> WheelPair | None:
        """One side's sample; returns the pair it completes, if any. ``received``: when it
        arrived (s, the stamps' epoch), to check its stamp against the topic's clock. Raises
        PairingError for a sample that is refused (counted under its reason)."""
        if side not in self.pending:
            raise ValueError(f"side: {side!r} is not right or left")
        if not math.isfinite(speed):
            self.counters["non-finite speed"] += 1
            raise PairingError(f"non-finite speed: {side} wheel data {speed!r}")
        if received is not None:
            verdict = self.clocks[side].check(stamp_ns / 1e9, received, speed)
            if verdict.kind == RESYNC:  # a restarted robot: its old stamps are no reference
                self.counters["resynchronised"] += 1
                self.last_pair_ns = self.newest_ns = None
                self._drop(side, len(self.pending[side]))
            elif not verdict.ok and "off the stream's clock" in verdict.reason:
                self.counters["stamp off the clock"] += 1
                raise PairingError(verdict.reason)
        if self.last_pair_ns is not None and stamp_ns <= self.last_pair_ns:
            self.counters["stamp not after the last pair"] += 1
            raise PairingError(
                f"stamp not after the last pair: {side} wheel at "
                f"{stamp_ns / 1e9:.6f} s, last pair at {self.last_pair_ns / 1e9:.6f} s"
            )
        self.newest_ns = stamp_ns if self.newest_ns is None else max(self.newest_ns, stamp_ns)
        other_side = "left" if side == "right" else "right"
        other = self.pending[other_side]
        match = self._closest(other, stamp_ns)
        if match is None:
            mine = self.pending[side]
            bisect.insort(mine, (stamp_ns, speed))
            self._expire()
            return None
        partner_ns, partner_speed = other[match]
        self._drop(other_side, match)  # older ones on the other side lost their partner
        del other[0]
        self._drop(side, bisect.bisect_left(self.pending[side], (stamp_ns, -math.inf)))
        self.last_pair_ns = max(stamp_ns, partner_ns)
        right, left = (speed, partner_speed) if side == "right" else (partner_speed, speed)
        self.counters["paired"] += 1
        return WheelPair(self.last_pair_ns, right, left)

    def _closest(self, queue: list[tuple[int, float]], stamp_ns: int) -> int | None:
        best = None
        if not queue:  # the usual first side of a pair
            return None
        for i, (t, _) in enumerate(queue):
            d = abs(t - stamp_ns)
            if d <= self.window_ns and (best is None or d < abs(queue[best][0] - stamp_ns)):
                best = i
        return best

    def _drop(self, side: str, count: int) -> None:
        """The ``count`` oldest pending samples of ``side`` will never be paired."""
        if count > 0:
            self.counters[f"unpaired {side}"] += count
            self.dropped.extend([side] * count)
            del self.pending[side][:count]

    def _expire(self) -> None:
        horizon_ns = self.newest_ns - HORIZON_NS
        for side, queue in self.pending.items():
            if queue and (queue[0][0] < horizon_ns or len(queue) > MAX_PENDING):
                old = bisect.bisect_left(queue, (horizon_ns, -math.inf))
                self._drop(side, max(old, len(queue) - MAX_PENDING))
