"""The one time policy of odos, for every stream of stamped samples (wheels, gyro, the ROS 2 wheel
topics, odom and joint states into tf_tree, joint_states' encoders). No middleware here.

A stream's stamps are its own clock. One sample must never become a reference that later genuine
samples have to beat, so no single stamp moves a stream's clock far:

- **Receipt time known** (live): a stamp is time only if its offset from the receipt time stays
  within ``tolerance`` of the stream's offset (learnt from the first sample, following slow
  drift), and not ahead of the stream by more than AHEAD_MARGIN_S both ways at once: moved
  from the stream's last sample further than the receipt time did plus one of the stream's
  steps, and an offset ahead of the learnt one. A stamp off by more (0, -2^31, a day ahead, a
  stale sample replayed, one line 0.9 s ahead) is refused. A late stamp that is the stream's
  next one out of a queue (the first after a pause of the receipt clock that covers its
  lateness, or one of a burst) is delayed, not off the clock: taken, teaching nothing.
- **Small step back** (a duplicate, a sample out of order, less than ``jump`` behind the last):
  refused and counted. Live, a sample the stream already took, sent again (same stamp, same
  reading: a backlog re-sent after a drop), is refused whatever its clock, never part of a run;
  other step backs (a clock stepped back, or the last accepted was a stray) join the run of
  candidates and confirm themselves like a jump.
- **Large jump** (more than ``jump`` behind the last, or, without receipt time, more than
  ``jump_ahead`` ahead of it): refused, unless ``resync_samples`` consecutive refused samples
  agree with each other (stamps increasing, within ``max_gap`` of each other, the same offset
  from the receipt time): that is a restarted source or a new clock, and the stream
  resynchronises to it (the caller takes the last of them as its new reference). With receipt
  times the run must also last: at least MIN_RESYNC_SPAN_S and two of the stream's own sample
  intervals, with no genuine sample between (each one ends the run). A burst from a second
  publisher, a dozen samples in a few milliseconds while the genuine stream goes on, is then
  refused whole instead of taking the stream over.

:meth:`StreamClock.check` says what a stamp means and takes an ok one as the stream's last. A
caller with rules of its own between the clock and acceptance (WheelOdometry: min_dt, max_gap,
plausible speeds) uses :meth:`StreamClock.observe` (the clock's verdict, nothing accepted),
:meth:`StreamClock.accept` once it took the sample, and :meth:`StreamClock.candidate` to put a
sample refused for its own reason into the same run of a possible new stream; each candidate may
carry a payload (a reading), and a resync verdict hands back the run's first sample with it.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

OK, REFUSED, RESYNC = "ok", "refused", "resync"

#: how far one sample within tolerance moves a stream's learnt clock offset (from the receipt
#: time, or the gyro's from the wheels'), as a fraction of its deviation: 1 % follows a clock's
#: drift (ppm) and a network's slow changes within a few hundred samples, while one sample at
#: the tolerance's edge moves the offset by 1 % of clock_tolerance only, so no run of stray
#: samples that each pass the check can walk the reference away from the genuine clock.
OFFSET_DRIFT_GAIN = 0.01

#: s; how far ahead of its stream a live stamp may be (see StreamClock._ahead): a stamp ahead
#: within clock_tolerance (+0.9 s) would become the reference the genuine samples after it must
#: beat (refused as out of order for 0.9 s). Such a stamp is a candidate of a new clock
#: instead: a source whose clock really stepped ahead confirms itself with resync_samples
#: consistent samples.
AHEAD_MARGIN_S = 0.05

#: how many of the samples a live stream took are remembered (stamp and payload), so that the
#: same ones sent again are known (2.56 s at 100 Hz)
TAKEN_SAMPLES = 256

#: s; the shortest receipt time a run of candidates must span before it is a new stream (and
#: two of the stream's own sample intervals, whichever is longer; see the module's docstring)
MIN_RESYNC_SPAN_S = 0.02

#: how fast the stream's sample interval (receipt time) is learnt from its accepted samples
INTERVAL_GAIN = 0.05

#: why a candidate was refused: ``OFF_CLOCK`` (its offset from the receipt time), the others
#: compare its stamp with the stream's last (the stamps of the run are comparable with it)
OFF_CLOCK = "off clock"


@dataclass(frozen=True)
class Verdict:
    kind: str  # ok, refused or resync
    reason: str = ""
    #: resync: the run's first sample (stamp s, its payload), and why its last was a candidate
    first: tuple[float, Any] | None = None
    cause: str = ""

    @property
    def ok(self) -> bool:
        return self.kind == OK


#: what _taken holds for a stamp it does not know (equal to no payload, None included)
_NOT_TAKEN = object()

#: the verdict on almost every sample, shared (Verdict is frozen)
_OK = Verdict(OK)


def step_rule(dt: float, jump: float) -> tuple[str, str]:
    """What a stamp ``dt`` (s) after the stream's last means: ('jump'|'duplicate'|'step back'|
    'ok', reason): a step back beyond ``jump`` is a jump (a restarted source, if a run of
    them agrees), a smaller one or a duplicate is refused. Shared by StreamClock and the
    vectorised replay (odos.odometry.batch via classify_interval)."""
    if dt < -jump:
        return "jump", f"time jumped back by {-dt:.3f} s"
    if dt == 0:
        return "duplicate", "duplicate stamp"
    if dt < 0:
        return "step back", f"out-of-order stamp ({dt:.6f} s behind)"
    return "ok", ""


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
        self.stamp_step = 0.0  # s, the stream's usual step between stamps, learnt (0: unknown)
        #: (stamp, receipt time) of the last live sample the clock judged on time (its caller
        #: may still refuse it for its own reasons: min_dt, a plausible speed)
        self._last_observed: tuple[float, float] | None = None
        #: receipt time of the last live sample the clock judged on time or delayed
        self._last_received: float | None = None
        #: the last live sample was delayed: a queue is being worked off (see _queued)
        self._draining = False
        #: the last TAKEN_SAMPLES live samples the clock judged on time, stamp -> payload
        self._taken: dict[float, Any] = {}
        self._taken_order: deque[float] = deque()
        self.interval = 0.0  # the stream's sample interval (receipt time, s), learnt
        self._candidates: list[tuple[float, float | None, Any]] = []

    def check(self, t: float, received: float | None = None, payload: Any = None) -> Verdict:
        """What the stamp ``t`` means; an ok or resync verdict makes it the stream's last.
        ``payload``: the sample's reading, which tells a sample sent again (the same stamp and
        reading) from a new one on a clock stepped back onto old stamps."""
        verdict = self.observe(t, received, payload)
        if verdict.kind != REFUSED:
            self.accept(t)
        return verdict

    def observe(
        self, t: float, received: float | None = None, payload: Any = None, ordered: bool = True
    ) -> Verdict:
        """The clock's verdict on ``t`` without taking it as the last (see accept): the
        receipt-clock check (a stamp within tolerance refines the offset), then, if ``ordered``
        (the caller has a reference to compare with), the step rule against the last stamp. A
        refused sample joins the run of candidates with its ``payload``."""
        if not isinstance(t, (int, float)) or not math.isfinite(t):
            return self._refuse(f"{self.name} is not finite: {t!r}", "not finite")
        if received is not None and self._taken.get(t, _NOT_TAKEN) == payload:
            # a sample the stream already took, sent again (a robot re-sending its backlog
            # after a drop): refused, never the start of a new clock's run
            return self._refuse(
                f"{self.name} {t:.3f} s: a sample already taken, sent again", "re-sent"
            )
        offset = None if received is None else t - received
        delayed = False
        if offset is not None:
            if self.offset is None:
                self.offset = offset
            else:
                deviation = offset - self.offset
                if deviation < -self.tolerance and self._queued(t, received, -deviation):
                    # late, but the next of the stream's own samples, out of a queue: delayed
                    # on the way (a stalled process or link delivering it), not another clock.
                    # Its lateness teaches neither the offset nor the interval (a burst would).
                    self.counters["delayed"] += 1
                    delayed = True
                elif abs(deviation) > self.tolerance:
                    return self.candidate(
                        t,
                        received,
                        f"{self.name} {t:.3f} s is {deviation:+.3f} s off the stream's "
                        f"clock (clock_tolerance {self.tolerance:g} s)",
                        payload,
                        OFF_CLOCK,
                    )
                ahead = 0.0 if delayed else self._ahead(t, received, deviation)
                if ahead > 0.0:
                    return self.candidate(
                        t,
                        received,
                        f"{self.name} {t:.3f} s is {ahead:+.3f} s off the stream's clock "
                        f"(ahead of it by more than {self._margin():g} s)",
                        payload,
                        OFF_CLOCK,
                    )
                if not delayed:
                    self.offset += OFFSET_DRIFT_GAIN * (offset - self.offset)  # slow drift
        if ordered and self.last is not None:
            dt = t - self.last
            kind, reason = step_rule(dt, self.jump)
            if kind == "jump" or (kind == "step back" and offset is not None):
                # live, samples behind the last that are not re-sent ones (refused above) are
                # a clock stepped back, or the last was a stray ahead: a run of them confirms
                # itself as a new clock does
                return self.candidate(t, received, reason, payload, kind)
            if kind != "ok":
                return self._refuse(reason, kind)
            if offset is None and dt > self.jump_ahead:
                return self.candidate(
                    t,
                    received,
                    f"{self.name} jumped ahead by {dt:.3f} s (beyond {self.jump_ahead:g} s)",
                    payload,
                    "jump ahead",
                )
        if received is not None:  # a genuine sample: the stream's own intervals
            self._last_received = received
            self._draining = delayed
            if not delayed:
                self._observed(t, received)
            self._taken[t] = payload
            order = self._taken_order
            order.append(t)
            if len(order) > TAKEN_SAMPLES:
                self._taken.pop(order.popleft(), None)  # the oldest
        return _OK  # the usual sample: no Verdict built (a frozen one costs ~3 us)

    def _queued(self, t: float, received: float, lateness: float) -> bool:
        """Whether a sample ``lateness`` s late is the stream's next one (within three of its
        learnt stamp steps of the last, and max_gap) out of a queue: the first after a pause
        of the receipt clock that covers its lateness (the stall), or one of a burst (it came
        within half a step of the one before). A stream late at its own rate (a host clock
        stepped, a link that stays slow) is none: its run of samples resynchronises the clock,
        as before; treated as delayed for good, its offset froze, and the first loss after
        it was a resync that dropped the loss's motion (a reviewer's). Within a queue being
        worked off (the sample before was delayed), a sample that came in under three quarters
        of its stamp's step is one of it too: a process starved of CPU works its queue off
        at less than twice the stream's rate (0.6 of a step apart at load: 34 of 90 refused,
        a run of -n 6), catching up all the same; a stream late at its own rate does not."""
        step, last, before = self.stamp_step, self.last, self._last_received
        if last is None or before is None or step <= 0.0:
            return False
        dt = t - last
        if not 0.0 < dt <= min(3.0 * step, self.max_gap):
            return False
        pause = received - before
        # proportional: dt - step / 4 let a queue 0.8 of a step apart alternate refused and
        # taken (never resynchronised) and took a 5 ms wobble at dt = 2-3 steps (a reviewer's)
        catching_up = self._draining and pause < 0.75 * dt
        return pause >= lateness - self.tolerance or pause < 0.5 * step or catching_up

    def _margin(self) -> float:
        return min(AHEAD_MARGIN_S, self.tolerance)

    def _ahead(self, t: float, received: float, deviation: float) -> float:
        """How far (s) beyond the margin a live stamp is ahead of its stream, or <= 0: it moved
        from the stream's last sample further than the receipt time did plus one of the
        stream's steps, and its offset from the receipt time is ahead of the stream's learnt
        one (``deviation``) too. Either alone happens to genuine samples: the first after lost
        samples whose predecessor came late; the first after a latency episode that lowered
        the learnt offset (delivery is in order, so it moves no further than the receipt time
        plus a step). A stray stamped ahead does both."""
        if self._last_observed is None:
            return 0.0
        step = self.stamp_step or self.max_gap  # not learnt yet (the first step teaches it)
        return min(self._excess(t, received) - step, deviation) - self._margin()

    def _excess(self, t: float, received: float) -> float:
        """How much further (s) the stamp ``t`` moved from the stream's last sample than the
        receipt time did (delivery is in order: at most one stamp step for a genuine one)."""
        prev = self._last_observed
        return (t - prev[0]) - (received - prev[1])

    def _observed(self, t: float, received: float) -> None:
        """A sample the clock took live: the stream's own sample interval (receipt time) and
        stamp step, learnt, and the sample the next one's ahead check starts from."""
        prev = self._last_observed
        if prev is not None:
            if 0.0 < received - prev[1] <= self.max_gap:
                self.interval += INTERVAL_GAIN * (received - prev[1] - self.interval)
            dt, step = t - prev[0], self.stamp_step
            if 0.0 < dt <= self.max_gap:
                if step == 0.0 or dt < step:  # a shorter step is taken at once (a backlog at
                    self.stamp_step = dt  # the start teaches it too: its stamps are apart)
                elif self._excess(t, received) <= 0.5 * step:
                    # a longer one slowly, and never from a sample that moved further than the
                    # receipt time: it may be a stray within the margin (strays walking ahead
                    # 0.04 s a sample made the step 0.056 s, and the allowance 0.106 s)
                    self.stamp_step = step + INTERVAL_GAIN * (dt - step)
        self._last_observed = (t, received)

    def accept(self, t: float) -> None:
        """The caller took the sample stamped ``t``: it is the stream's last; no run pending."""
        self.last = float(t)
        self._candidates.clear()

    def forget_run(self) -> None:
        """No run of candidates pending (a restored state: its refused samples are gone)."""
        self._candidates.clear()

    def candidate(
        self,
        t: float,
        received: float | None,
        reason: str,
        payload: Any = None,
        cause: str = "",
    ) -> Verdict:
        """Refuse a sample (for ``reason``); the ``resync_samples``-th of a run that agrees with
        itself (stamps increasing within max_gap, one offset from the receipt time) is a resync:
        the offset is the run's, and the verdict names the run's first sample. The caller
        accepts the resync (check does; accept)."""
        offset = None if received is None else t - received
        c = self._candidates
        if (
            c
            and 0 < t - c[-1][0] <= self.max_gap
            and (offset is None or c[-1][1] is None or abs(offset - c[-1][1]) <= self.tolerance)
        ):
            c.append((t, offset, payload))
        else:
            c[:] = [(t, offset, payload)]
        if len(c) < self.resync_samples or not self._run_lasts(c):
            return self._refuse(reason, "clock jump")
        first = (c[0][0], c[0][2])
        run_step = (c[-1][0] - c[0][0]) / (len(c) - 1) if len(c) > 1 else 0.0  # its own step
        c.clear()
        self.counters["resynchronised"] += 1
        if offset is not None:
            self.offset = offset
            self._last_observed = (t, received)
            self._last_received = received
            self._draining = False
            if run_step > 0.0:
                self.stamp_step = run_step
        return Verdict(RESYNC, f"resynchronised to a new stream ({reason})", first, cause)

    def _run_lasts(self, run: list[tuple[float, float | None, Any]]) -> bool:
        """Whether the run's receipt times span MIN_RESYNC_SPAN_S and two sample intervals
        (always, without receipt times: the stamps alone judge a log)."""
        (t0, offset0, _), (t1, offset1, _) = run[0], run[-1]
        if offset0 is None or offset1 is None:
            return True
        return (t1 - offset1) - (t0 - offset0) >= max(MIN_RESYNC_SPAN_S, 2.0 * self.interval)

    def _refuse(self, reason: str, kind: str) -> Verdict:
        self.counters[kind] += 1
        return Verdict(REFUSED, reason)


def stray_runs(t: Sequence[float], resync_samples: int) -> list[tuple[int, int]]:
    """The runs ``(start, stop)`` of a log's samples stamped off their stream: fewer than
    ``resync_samples`` samples after which the stamps come back between the last one before
    them and theirs (30.49 s in a stream at 29.99, 30.00, ...; 300000 s in the same place), or
    as many stamped behind it after which the stream goes on (-5 s, or 0.5 s, there). Such
    a run (a bad line, a clock glitch) is refused whole, never the reference the stream's later
    genuine samples must beat; a longer run is a new clock, which the stream resynchronises to
    as it does live. Only a log can look ahead like this: live, the receipt clock judges each
    sample as it arrives. Cost: one pass over the steps, then a few samples at each step back
    (steps back are rare)."""
    import numpy as np  # logs are arrays

    t = np.asarray(t, dtype=float)
    runs: list[tuple[int, int]] = []
    if len(t) < 2:
        return runs
    with np.errstate(invalid="ignore"):
        steps_back = (np.flatnonzero(np.diff(t) < 0) + 1).tolist()
    step = None  # the stream's usual step (s), learnt at the first step back
    done = 0
    for back in steps_back:
        if back < done:
            continue
        if step is None:
            step = float(np.median(np.diff(t)))
        start = back - 1
        while start > done and back - start < resync_samples and t[start - 1] > t[back]:
            start -= 1  # the run ahead reaches back this far
        behind = t[start - 1] if start > 0 else -math.inf
        ahead = back - start < resync_samples and behind < t[back] < t[start]
        resumed = next(  # or the run from here is behind the stream, which goes on after it
            (k for k in range(back + 1, min(back + resync_samples, len(t))) if t[k] > t[back - 1]),
            None,
        )
        if resumed is not None and not np.all(t[back:resumed] < t[back - 1]):
            resumed = None
        if ahead and resumed is not None:  # either reading fits: the one whose removal leaves
            # the stream's usual step (a sample 2 ms behind its neighbour is not one ahead)
            ahead = start > 0 and abs(t[back] - behind - (back - start + 1) * step) <= abs(
                t[resumed] - t[back - 1] - (resumed - back + 1) * step
            )
        if ahead:
            runs.append((start, back))  # ahead of the stream, which goes on behind them
            done = back
        elif resumed is not None:
            runs.append((back, resumed))
            done = resumed
    return runs
