"""Gyro yaw-rate fusion: a Kalman filter of heading, gyro bias and gyro scale, free of
middleware.

Why: heading is what wheel odometry gets worst (a slip becomes a permanent heading error) and what
a gyro measures best, apart from its bias. robot_localization has no bias state, so its bias ends
up in the heading; this filter estimates it, and the scale an uncalibrated gyro gets wrong.

Model. The gyro reads ``g = gyro_scale (1 + s) w + gyro_bias + b + n``: n white
(``gyro_noise_density``), b a random walk (``gyro_bias_random_walk``), s a small scale error (prior
``gyro_scale_std``); a sample is the mean rate over the interval that ends at its stamp (what a
MEMS gyro's output filter gives). The state is [theta, b, s, e], e the quantisation error of the
wheels' heading reading (a tick of each wheel): modelled as an error of the reading, it does not
accumulate as white noise on the increments would.

Over each wheel interval the gyro's integral predicts the heading change; the wheels' change over
the same interval (by the stamps of both streams, never their arrival) measures
theta_k - theta_(k-1) + e_k - e_(k-1) + slip noise, by stochastic cloning (the previous heading
and quantisation error join the state for the update, then leave). An innovation beyond
``slip_gate`` variances (chi-square, 1 DOF) is a wheel slipping: the gyro alone moves the heading
and the event is counted. Standing still no tick changes, e_k = e_(k-1), and the wheels say "no
turn" exactly: the bias converges within seconds. When no gyro sample covers an interval the
wheels alone move the heading (its variance grows by theirs) and the filter says so; it picks up
again without a jump.

Two choices keep the filter unbiased (both were measured wrong first): the wheels' noise variance
comes from their smoothed speeds, not from the sample's own |dphi| (which carries its quantisation
error); the scale's Jacobian uses the turn rate smoothed over earlier samples, not this step's
(which carries this step's noise).

Plain floats for the 6x6 update (numpy's per-call cost dominates at that size);
:class:`GyroPairing` holds wheel samples until the gyro covers their stamp, the same way live
and in replay.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from dataclasses import dataclass
from itertools import chain

import numpy as np

from .parameters import LocalisationParameters
from .stamps import OFFSET_DRIFT_GAIN, StreamClock

#: the scale's random walk, 1/sqrt(s): tiny (a scale drifts with temperature only), not zero, so
#: the filter never becomes certain of it
SCALE_RANDOM_WALK = 1e-5
RATE_SMOOTHING_S = 0.2  # s
#: fusion is reported as begun or lost only after the new state held this long (s, by the
#: wheels' stamps): one late gyro sample under CPU load is no "lost"/"began" pair of log lines
FUSION_HOLD_S = 0.5
#: a gyro whose bias jumped: the wheels and the gyro disagree in every quarter of this window
#: (s), all the same way, beyond 3 sigma each. A slip is shorter than a quarter-window pair
#: (the simulator's: 0.3 s), so it never looks like one.
BIAS_JUMP_WINDOW_S = 1.0
_QUARTERS = 4


@dataclass(frozen=True)
class HeadingStep:
    dtheta: float  # rad, the heading change to apply over the interval
    fused: bool  # the gyro covered the interval
    slip: bool = False  # the wheels disagreed beyond the gate: the gyro alone moved the heading
    innovation: float = 0.0  # rad, wheels minus gyro prediction
    #: "fusing" when the gyro covers the intervals again (or for the first time), "lost" when it
    #: stops covering them after it did (both after FUSION_HOLD_S), "bias jump" when the gyro's
    #: bias was re-learnt, else ""
    event: str = ""
    bias_jump: float = 0.0  # rad/s, what the re-learnt bias moved by


class GyroHeadingFilter:
    """Heading variance, gyro bias and scale; the heading itself stays with the odometry."""

    def __init__(self, cfg: LocalisationParameters | None = None):
        self.cfg = cfg or LocalisationParameters()
        self.counters: Counter[str] = Counter()
        self.samples: deque[tuple[float, float]] = deque()  # (stamp s, rate rad/s)
        self.reset()

    def reset(self, heading_variance: float = 0.0) -> None:
        c = self.cfg
        self.b = 0.0  # rad/s, on top of gyro_bias
        self.s = 0.0  # relative, on top of gyro_scale
        self.e = 0.0  # rad, the wheels' heading reading's quantisation error (its estimate)
        self._rate = 0.0  # rad/s, the turn rate smoothed (the scale's Jacobian)
        # [theta, b, s, e]
        self._P = [[0.0] * 4 for _ in range(4)]  # rows of floats: this runs at the wheel rate
        for i, v in enumerate(
            (
                heading_variance,
                c.gyro_bias_initial_std**2,
                c.gyro_scale_std**2 + SCALE_RANDOM_WALK**2,
                0.0,
            )
        ):
            self._P[i][i] = v
        self.samples.clear()
        self.fusing: bool | None = None  # None until the first interval (reported state)
        self._covered: bool | None = None  # whether the last interval was covered
        self._covered_since = 0.0  # s (wheel stamp) when that began
        self._ever_fused = False
        self._window = _DisagreementWindow()
        self.clock = StreamClock(
            c.clock_tolerance, c.resync_samples, c.time_jump_reset, c.max_gap, name="gyro stamp"
        )
        self.clock_offset: float | None = None  # s, the gyro's clock minus the wheels'
        self._arrivals = 0  # gyro samples offered since fusion was last reported
        self._clock_refusals = 0  # of them, refused as off the wheels' clock

    def set_heading_variance(self, variance: float) -> None:
        """The heading was set from outside (set_pose): its variance, no correlation left."""
        for i in range(4):
            self._P[0][i] = self._P[i][0] = 0.0
        self._P[0][0] = variance

    @property
    def heading_variance(self) -> float:
        return self._P[0][0]

    @property
    def P(self) -> np.ndarray:
        """The covariance of [theta, b, s, e] (a copy)."""
        return np.array(self._P)

    @property
    def bias(self) -> float:
        """The gyro's estimated bias, rad/s (gyro_bias plus the online part)."""
        return self.cfg.gyro_bias + self.b

    @property
    def scale(self) -> float:
        """The gyro's estimated scale (gyro_scale refined online, in turns)."""
        return self.cfg.gyro_scale * (1.0 + self.s)

    # --- gyro samples -----------------------------------------------------------------------

    def add_gyro(
        self,
        t: float,
        rate: float,
        wheel_stamp: float | None = None,
        received: float | None = None,
        wheel_offset: float | None = None,
    ) -> str:
        """One yaw-rate sample (s, rad/s); returns why it was refused, or ''.

        Its clock is checked against the wheels': ``wheel_stamp`` the newest wheel stamp seen
        (a gyro stamp more than clock_tolerance + imu_max_delay ahead of it is refused: it
        would "cover" wheel stamps it never measured), and live ``received`` (its receipt time)
        with ``wheel_offset`` (the wheels' stamp minus receipt time): the gyro's clock offset
        from the wheels' is estimated, and a gyro more than clock_tolerance ahead is refused.
        Then the one time policy (odos.odometry.stamps) on its own stream: no single stamp
        locks it."""
        self._arrivals += 1
        for name, value in (("stamp", t), ("angular_velocity.z", rate)):
            if not isinstance(value, (int, float)) or not math.isfinite(value):
                return f"{name} is not finite: {value!r}"
        if abs(rate) > self.cfg.max_gyro_rate:
            return (
                f"angular_velocity.z {rate:.4g} rad/s beyond max_gyro_rate "
                f"{self.cfg.max_gyro_rate:g}"
            )
        tol = self.cfg.clock_tolerance
        if received is not None and wheel_offset is not None:
            offset = (t - received) - wheel_offset
            # the one drift rule of every learnt clock offset (stamps.OFFSET_DRIFT_GAIN); the
            # refusal below judges each sample's own offset, so the estimate only names it
            self.clock_offset = (
                offset
                if self.clock_offset is None
                else self.clock_offset + OFFSET_DRIFT_GAIN * (offset - self.clock_offset)
            )
            # only ahead is refused: a gyro ahead "covers" wheel stamps it never measured; one
            # behind (or slow to arrive: its path may have an extra hop) covers none, and the
            # pairing lets the wheels go on alone (the diagnosis then names the clock)
            if offset > tol:
                self._clock_refusals += 1
                self.counters["off the wheels' clock"] += 1
                return (
                    f"gyro stamp {t:.3f} s is {offset:+.3f} s off the wheels' clock "
                    f"(clock_tolerance {tol:g} s)"
                )
        if wheel_stamp is not None and t - wheel_stamp > tol + self.cfg.imu_max_delay:
            self._clock_refusals += 1
            self.counters["off the wheels' clock"] += 1
            # the same words as the refusal above (measured from the wheels' newest stamp): one
            # fault, one counter and one log line, whichever check catches it first
            return (
                f"gyro stamp {t:.3f} s is {t - wheel_stamp:+.3f} s off the wheels' clock "
                f"(clock_tolerance {tol:g} s)"
            )
        verdict = self.clock.check(t, received, rate)
        if verdict.kind == "refused":
            return verdict.reason
        if verdict.kind == "resync":  # a restarted gyro: its old samples are another clock
            self.samples.clear()
            self.counters["resynchronised"] += 1
        self.samples.append((float(t), float(rate)))
        return ""

    def diagnosis(self, wheel_stamp: float | None) -> str:
        """Why no gyro sample covers the wheels' stamp: late, stopped, or on another clock."""
        newest = self.covered_until()
        lag = None if newest is None or wheel_stamp is None else wheel_stamp - newest
        where = "none" if newest is None else f"{newest:.3f}"
        if self._clock_refusals or (
            lag is not None and self._arrivals and abs(lag) > (self.cfg.clock_tolerance)
        ):
            off = "" if self.clock_offset is None else f", {self.clock_offset:+.3f} s"
            return f"on another clock (newest gyro stamp {where}{off} off the wheels')"
        if self._arrivals:
            return f"late (newest gyro stamp {where}, {lag or 0.0:.3f} s behind the wheels')"
        return f"stopped (no gyro sample since {where})"

    def covered_until(self) -> float | None:
        return self.samples[-1][0] if self.samples else None

    def integral(self, t0: float, t1: float) -> float | None:
        """The gyro's integral over (t0, t1], rad, or None when its samples do not cover it
        (or leave a hole longer than max_gap in it). Samples older than needed are dropped."""
        q = self.samples
        while len(q) >= 2 and q[1][0] <= t0:
            q.popleft()
        if not q or q[0][0] > t0 or q[-1][0] < t1:
            return None
        total, prev = 0.0, q[0][0]
        for t, rate in q:
            if t <= t0:
                prev = t
                continue
            if t - prev > self.cfg.max_gap:
                return None
            lo, hi = max(prev, t0), min(t, t1)
            if hi > lo:
                total += rate * (hi - lo)
            if t >= t1:
                break
            prev = t
        return total

    # --- the filter ---------------------------------------------------------------------------

    def step(
        self,
        t0: float,
        t1: float,
        dtheta_wheels: float,
        var_wheels: float,
        quantisation: float = 0.0,
        wheels_moved: bool = True,
    ) -> HeadingStep:
        """The heading change over (t0, t1] given the wheels' (rad), the variance of their slip
        noise over it (rad^2), the variance of one reading's quantisation (rad^2: a tick of each
        wheel) and whether any tick changed (if none did, the quantisation error is the same at
        both ends and cancels exactly: standing still is an exact "no turn")."""
        self._quantisation = quantisation
        g = self.integral(t0, t1)
        if g is None:
            event = self._report(False, t1)
            return self._wheels_alone(t1 - t0, dtheta_wheels, var_wheels + 2 * quantisation, event)
        event = self._report(True, t1)
        c = self.cfg
        dt = t1 - t0
        k = c.gyro_scale * (1.0 + self.s)
        predicted = (g - (c.gyro_bias + self.b) * dt) / k
        # [theta_k, b, s, e_k, theta_(k-1), e_(k-1)]: the previous heading and quantisation error
        # join the state for the update (stochastic cloning), then leave. Plain floats: numpy's
        # per-call cost on 6x6 matrices is most of the time here.
        P = self._P
        A = [row + [row[0], row[3]] for row in P]
        A.append(P[0] + [P[0][0], P[0][3]])
        A.append(P[3] + [P[3][0], P[3][3]])
        # A = F A F^T with F the identity but for row 0 (theta_k depends on b and s)
        f_b = -dt / k
        # d(predicted)/ds = -(turn)/(1 + s), the turn from the gyro's rate smoothed over the
        # samples before this one: this step's own turn carries this step's noise, and a
        # Jacobian correlated with the innovation drags the scale (and the bias) off
        f_s = -self._rate * dt / (1.0 + self.s)
        a = 1.0 - math.exp(-dt / RATE_SMOOTHING_S)
        self._rate += a * (predicted / dt - self._rate)
        r0, r1, r2 = A[:3]
        for j in range(6):
            r0[j] += f_b * r1[j] + f_s * r2[j]
        for row in A:
            row[0] += f_b * row[1] + f_s * row[2]
        A[0][0] += c.gyro_noise_density**2 * dt / (k * k)
        A[1][1] += c.gyro_bias_random_walk**2 * dt
        A[2][2] += SCALE_RANDOM_WALK**2 * dt
        e_prev = self.e
        if wheels_moved:  # a new reading's quantisation error, independent of the last
            for row in A:
                row[3] = 0.0
            A[3] = [0.0, 0.0, 0.0, quantisation, 0.0, 0.0]
            e_now = 0.0
        else:
            e_now = e_prev
        # the wheels' change = theta_k - theta_(k-1) + e_k - e_(k-1) + slip noise
        h_a = [w + x - y - z for w, x, y, z in zip(A[0], A[3], A[4], A[5], strict=False)]  # H A
        innovation_var = h_a[0] + h_a[3] - h_a[4] - h_a[5] + var_wheels
        innovation = dtheta_wheels - (predicted + e_now - e_prev)
        if innovation * innovation > c.slip_gate * innovation_var:
            self.counters["slip rejected"] += 1
            self._P = [row[:4] for row in A[:4]]
            self.e = e_now
            step = HeadingStep(predicted, fused=True, slip=True, innovation=innovation, event=event)
        else:
            gain = [h / innovation_var for h in h_a]
            self.b += gain[1] * innovation
            self.s += gain[2] * innovation
            self.e = e_now + gain[3] * innovation
            # P - K S K^T, with K S = (H A)^T: symmetric by construction
            P = [[A[i][j] - gain[i] * h_a[j] for j in range(4)] for i in range(4)]
            for i in range(4):  # a variance the wheels pin down exactly: roundoff, not < 0
                if P[i][i] < 0.0:  # (hypothesis found -5.2e-23 for the heading's)
                    P[i][i] = 0.0
            self._P = P
            self.counters["fused"] += 1
            step = HeadingStep(
                predicted + gain[0] * innovation, fused=True, innovation=innovation, event=event
            )
        return self._bias_jump(t1, dt, k, innovation, dtheta_wheels, var_wheels, step)

    def _bias_jump(self, t1, dt, k, innovation, dtheta_wheels, var_wheels, step) -> HeadingStep:
        """The gyro's bias jumped if the wheels and the gyro disagree persistently: in every
        quarter of the last BIAS_JUMP_WINDOW_S, the same way, beyond 3 sigma of what the wheels'
        noise, the quantisation and the gyro's noise explain. Then the wheels are believed:
        the bias is re-learnt from the disagreement (its variance widened by it) and the heading
        the gyro moved wrongly over the window is given back to the wheels'."""
        c = self.cfg
        window = self._window
        window.append(t1, innovation, dtheta_wheels - step.dtheta, var_wheels, dt)
        window.drop_older(t1, BIAS_JUMP_WINDOW_S)
        w = window.entries
        span = t1 - w[0][0] + w[0][4]
        if span < BIAS_JUMP_WINDOW_S * 0.999 or len(w) < 2 * _QUARTERS:
            return step
        quarter = BIAS_JUMP_WINDOW_S / _QUARTERS
        start = t1 - BIAS_JUMP_WINDOW_S
        floor = 2 * self._quantisation + c.gyro_noise_density**2 * quarter / (k * k)
        floor += self._P[1][1] * quarter * quarter
        # Four quarters beyond 3 sigma the same way sum to |S| > 3 (sum of their sigmas) >=
        # 3 sqrt(V + 4 floor) (S, V: the window's innovations and variances). Below half of
        # that square no quarter check can find a jump: most steps end here, in O(1) (the
        # running sums' roundoff is far inside the factor 2; a non-finite sum compares False
        # and the quarters are judged)
        total = window.innovation_sum
        if total * total < 4.5 * (window.variance_sum + _QUARTERS * floor):
            return step
        # The window is in stamp order, so each quarter is a run of it: each is summed and
        # judged as soon as it is complete, and the first that does not agree ends the check
        # (most steps: the first quarter; the sums are the same additions in the same order).
        # (an end marker in quarter _QUARTERS closes the last one)
        sign = 0.0
        q, total, var_sum = 0, 0.0, 0.0
        for i, innov, var in chain(
            ((min(int((x[0] - start) / quarter), _QUARTERS - 1), x[1], x[3]) for x in w),
            ((_QUARTERS, 0.0, 0.0),),
        ):
            while q < i:
                if q == 0:
                    sign = math.copysign(1.0, total)
                if total * sign <= 0 or total * total <= 9.0 * (var_sum + floor):
                    return step
                q, total, var_sum = q + 1, 0.0, 0.0
            total += innov
            var_sum += var
        total = sum(x[1] for x in w)
        jump = -k * total / span  # rad/s of gyro reading: what the bias moved by
        given_back = sum(x[2] for x in w)
        self.b += jump
        self._P[1][1] += jump * jump
        for i in (0, 2, 3):
            self._P[1][i] = self._P[i][1] = 0.0
        window.clear()
        self.counters["bias re-learnt"] += 1
        return HeadingStep(
            step.dtheta + given_back,
            fused=True,
            slip=step.slip,
            innovation=step.innovation,
            event=step.event or "bias jump",
            bias_jump=jump,
        )

    def _report(self, covered: bool, t1: float) -> str:
        """Fusion begins or ends with hysteresis: the reported state changes (and an event is
        returned) only once the new state has held FUSION_HOLD_S of the wheels' time."""
        if covered != self._covered:
            self._covered, self._covered_since = covered, t1
        first = covered and not self._ever_fused  # the first fusion is said at once
        if covered == self.fusing or (t1 - self._covered_since < FUSION_HOLD_S and not first):
            return ""
        self._ever_fused = self._ever_fused or covered
        before, self.fusing = self.fusing, covered
        self._arrivals = self._clock_refusals = 0
        if covered:
            return "fusing"
        if before:
            self.counters["lost"] += 1
            return "lost"
        return ""

    def _wheels_alone(
        self, dt: float, dtheta_wheels: float, var_wheels: float, event: str = ""
    ) -> HeadingStep:
        self._window.clear()  # a bias jump is judged on consecutive fused intervals
        self.counters["wheels alone"] += 1
        self._P[0][0] += var_wheels
        self._P[1][1] += self.cfg.gyro_bias_random_walk**2 * dt
        self._P[2][2] += SCALE_RANDOM_WALK**2 * dt
        return HeadingStep(dtheta_wheels, fused=False, event=event)

    # --- persistence --------------------------------------------------------------------------

    def snapshot(self) -> list[float]:
        return [self.b, self.s, self.e, *(v for row in self._P for v in row)]

    def restore(self, state) -> None:
        if len(state) != 19 or not all(math.isfinite(v) for v in state):
            raise ValueError(f"state: gyro has {len(state)} entries or a non-finite one")
        self.b, self.s, self.e = (float(v) for v in state[:3])
        values = [float(v) for v in state[3:]]
        self._P = [values[4 * i : 4 * i + 4] for i in range(4)]


class _DisagreementWindow:
    """The bias-jump check's last BIAS_JUMP_WINDOW_S of fused steps, in stamp order, as
    (t1, innovation, wheels - applied, variance, dt), with running sums of the innovations and
    the variances; resummed from the entries every RESUM appends, so their roundoff never
    builds up (and a non-finite entry stops counting once it has left)."""

    RESUM = 64

    __slots__ = ("entries", "innovation_sum", "variance_sum", "_appends")

    def __init__(self):
        self.entries: deque = deque()
        self.clear()

    def clear(self) -> None:
        self.entries.clear()
        self.innovation_sum = self.variance_sum = 0.0
        self._appends = 0

    def append(self, t1: float, innovation: float, given_back: float, variance: float, dt):
        self.entries.append((t1, innovation, given_back, variance, dt))
        self._appends += 1
        if self._appends >= self.RESUM:
            self._appends = 0
            self.innovation_sum = sum(x[1] for x in self.entries)
            self.variance_sum = sum(x[3] for x in self.entries)
        else:
            self.innovation_sum += innovation
            self.variance_sum += variance

    def drop_older(self, t1: float, seconds: float) -> None:
        """Drop the entries more than ``seconds`` before ``t1``."""
        entries = self.entries
        while entries and t1 - entries[0][0] > seconds:
            _, innovation, _, variance, _ = entries.popleft()
            self.innovation_sum -= innovation
            self.variance_sum -= variance


class GyroPairing:
    """Holds wheel samples until the gyro covers their stamp: pairing by the streams' own stamps.
    A wheel sample is released when a gyro sample at or after its stamp has arrived, or when a
    wheel sample ``imu_max_delay`` newer arrives without one (the gyro is late or gone: the
    wheels go on alone, never held back longer)."""

    #: more waiting samples than this means stamps that will never be covered: the oldest go on
    MAX_PENDING = 1000

    def __init__(self, gyro: GyroHeadingFilter, max_delay: float):
        self.gyro = gyro
        self.max_delay = max_delay
        self.pending: deque = deque()  # (stamp, item)

    def offer_wheels(self, t: float, item) -> list:
        self.pending.append((t, item))
        return self._ready(newest_wheel=t)

    def flush(self) -> list:
        """Everything still waiting (the end of a log: the wheels go on alone)."""
        out = [item for _, item in self.pending]
        self.pending.clear()
        return out

    def offer_gyro(self) -> list:
        """Call after a gyro sample was accepted."""
        return self._ready(newest_wheel=None)

    def _ready(self, newest_wheel: float | None) -> list:
        covered = self.gyro.covered_until()
        out = []
        while self.pending:
            t, item = self.pending[0]
            ok = covered is not None and covered >= t
            late = newest_wheel is not None and newest_wheel - t >= self.max_delay
            if not (ok or late or not math.isfinite(t) or len(self.pending) > self.MAX_PENDING):
                break
            self.pending.popleft()
            out.append(item)
        return out
