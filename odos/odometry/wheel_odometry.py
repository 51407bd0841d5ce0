"""WheelOdometry: the dead-reckoning state machine, free of any middleware.

It accepts cumulative ticks, cumulative wheel angles, wheel speeds or body twist, each with the
sample's own stamp (seconds). It never reads a clock and never assumes a nominal period.

Rules (the ones diff_drive_controller gets wrong are marked *):
- The first reading of ticks or angles is the reference, not motion from zero.*
- Tick counters of a fixed width wrap; increments are taken modulo the width.*
- With positions, the increment between accepted samples is integrated, so a dropped or rejected
  message loses no distance; a gap longer than ``max_gap`` is reported and still bridged, its
  position variance grown by the path it may have taken (covariance.bridged_gap_variance).
- A resync (a run of refused samples that agree with each other) keeps the known motion: with
  positions the increment from the old reference (or, if that is implausible, a counter reset,
  from the first of the run) to the new reference is integrated.
- With speeds (or twist), a gap longer than ``max_gap`` is reported and not bridged by a guess.
- Non-finite values, dt <= 0 (duplicates, out of order) and dt < ``min_dt`` are rejected and
  counted; the state is unchanged. A stamp more than ``time_jump_reset`` behind the last one is
  refused too; ``resync_samples`` of them in a row that agree with each other are a restarted
  source, which resynchronises with the pose kept (odos.odometry.stamps: the one time policy).
- Live, a sample naming another source instance than the reference's is refused until
  ``resync_samples`` consistent samples of that one instance confirm it (a restarted bridge);
  then it is the reference, the pose kept and the run's own motion integrated.
- Integration does not depend on any velocity command.*
- The heading is wrapped to [-pi, pi).*
"""

from __future__ import annotations

import enum
import math
from collections import Counter, deque
from dataclasses import dataclass, replace

import numpy as np

from .covariance import bridged_gap_variance, propagate, step_noise, to_matrix
from .encoders import tick_difference
from .gyro import GyroHeadingFilter
from .integration import step_terms, wrap_angle
from .kinematics import DiffDriveKinematics
from .parameters import MAX_POSITION_M, KinematicsParameters, LocalisationParameters
from .stamps import OFF_CLOCK, OK, REFUSED, StreamClock, Verdict, step_rule


class Status(enum.Enum):
    INTEGRATED = "integrated"  # the pose moved on to this sample's stamp
    REFERENCE = "reference"  # first sample (or first after a reset): nothing to integrate yet
    GAP_SKIPPED = "gap skipped"  # speeds across a gap longer than max_gap: not bridged
    REJECTED = "rejected"  # the sample was refused; state unchanged


@dataclass(frozen=True)
class Update:
    status: Status
    reason: str = ""
    reset: bool = False  # the state was reset before this sample (a backwards time jump)
    gap: bool = False  # the interval was longer than max_gap
    resync: bool = False  # a new stream became the reference (the pose was kept)
    slip: bool = False  # the gyro gate refused the wheels' turn over this interval
    #: "fusing" or "lost": the gyro began or stopped covering the intervals; "bias jump"
    gyro_event: str = ""
    bias_jump: float = 0.0  # rad/s: the gyro's bias was re-learnt, moved by this
    source_changed: bool = False  # another source instance took the reference over


#: ``source`` of an update when the caller does not track instances (offline replay): no
#: instance rule. (None is a sample that names no instance.)
UNTRACKED = object()


def corrected_twist(v, w, cfg: LocalisationParameters):
    """A body-twist log's (v, w) with its calibrated scale and bias (scalars or arrays)."""
    return (cfg.linear_scale * v + cfg.linear_bias, cfg.angular_scale * w + cfg.angular_bias)


def classify_interval(dt: float, cfg: LocalisationParameters) -> tuple[str, str]:
    """What a sample dt (s) after the last accepted one means: ('reset'|'reject'|'gap'|'ok',
    reason). Shared by the per-sample and the vectorised paths; the step rule is the one time
    policy's (odos.odometry.stamps.step_rule), min_dt and max_gap are the odometry's own."""
    kind, reason = step_rule(dt, cfg.time_jump_reset)
    if kind == "jump":
        return "reset", reason
    if kind != "ok":
        return "reject", reason
    if dt < cfg.min_dt:
        return "reject", f"dt {dt:.3g} s below min_dt {cfg.min_dt:g} s"
    if dt > cfg.max_gap:
        return "gap", f"gap of {dt:.3f} s (max_gap {cfg.max_gap:g} s)"
    return "ok", ""


#: Trajectory.status holds these small codes (a 10-million-row log needs no string objects).
STATUS_CODE = {Status.REFERENCE: 0, Status.INTEGRATED: 1, Status.GAP_SKIPPED: 2}


#: A reading of 0 (a counter that restarted), per reference kind.
_ZERO = {"_ref_ticks": (0, 0), "_ref_angles": (0.0, 0.0)}


class WheelOdometry:
    """Pose (x, y, yaw) of base_frame in odom, its 3x3 covariance and the body twist."""

    def __init__(
        self,
        localisation: LocalisationParameters | None = None,
        kinematics: KinematicsParameters | None = None,
    ):
        self.cfg = localisation or LocalisationParameters()
        self.encoder = kinematics or KinematicsParameters()
        self.kin = DiffDriveKinematics(self.encoder)
        self.counters: Counter[str] = Counter()
        #: localisation.imu_fusion = gyro: the heading filter (feed it with add_gyro)
        self.gyro = GyroHeadingFilter(self.cfg) if self.cfg.imu_fusion == "gyro" else None
        # the variance of one heading reading's quantisation (a tick of each wheel, uniform):
        # the gyro filter models it as an error of the reading, so it does not accumulate
        tick = 2.0 * math.pi / self.encoder.ticks_per_revolution
        self._heading_quantisation = (
            (self.kin.jacobian[2] ** 2 + self.kin.jacobian[3] ** 2) * tick**2 / 12
        )
        self.reset()

    # --- state ------------------------------------------------------------------------------

    def reset(self) -> None:
        """Back to the initial pose, zero covariance and no reference."""
        #: the stream's clock (the one time policy): its last accepted stamp (``stamp``), its
        #: offset from the receipt time (``_offset``) and the run of refused samples that may
        #: be a new stream (each with its reading)
        self.clock = StreamClock(
            self.cfg.clock_tolerance,
            self.cfg.resync_samples,
            self.cfg.time_jump_reset,
            self.cfg.max_gap,
            name="stamp",
        )
        self.x, self.y, self.theta = (float(v) for v in self.cfg.initial_pose)
        self.theta = float(wrap_angle(self.theta))
        self.cov6 = _ZERO6  # (xx, xy, xtheta, yy, ytheta, thetatheta)
        self.v = 0.0  # m/s, mean over the last interval (or the rolling window)
        self.w = 0.0  # rad/s
        self.twist_cov3 = (0.0, 0.0, 0.0)  # (vv, vw, ww)
        self.distance = 0.0  # m travelled (sum of |ds|)
        self._ref_ticks: tuple[int, int] | None = None
        self._ref_angles: tuple[float, float] | None = None
        self._pending_speeds: tuple[float, float] | None = None
        self._window: deque = deque(maxlen=self.cfg.velocity_rolling_window_size)
        #: (instance, [(t, offset, reading)]): the consistent run of samples of another instance
        #: than the reference's, refused until resync_samples of them confirm it
        self._instance_run: tuple = (None, [])
        self._wheel_speed_smoothed = (0.0, 0.0)  # rad/s, |speed| of each wheel, low-passed
        #: rad: each wheel's angle turned, summed over the accepted increments (what
        #: joint_states publishes: one wheel-position rule for both services)
        self.wheel_angles = (0.0, 0.0)
        self.wheel_speeds = (0.0, 0.0)  # rad/s, each wheel over the last interval
        #: the source instance the reference belongs to (an encoder_bridge's instance id; None:
        #: samples that name none) and whether this process has seen it continue the reference
        #: (a restored reference is not confirmed until that same instance sends again)
        self.source: str | None = None
        self._source_confirmed = True
        if self.gyro is not None:
            self.gyro.reset()

    def source_restarted(self) -> None:
        """The encoder source restarted (a new liveliness token, say): its next sample is the
        reference. The pose and covariance stay; nothing is integrated across the restart."""
        self._ref_ticks = self._ref_angles = self._pending_speeds = None
        self.clock.reset()
        self._instance_run = (None, [])
        self.counters["source restarts"] += 1

    @property
    def stamp(self) -> float | None:
        """s, the last accepted sample's stamp (on the reference's clock)."""
        return self.clock.last

    @stamp.setter
    def stamp(self, value: float | None) -> None:
        self.clock.last = value

    @property
    def _offset(self) -> float | None:
        """live: the stream's stamp minus receipt time, s (the clock's)."""
        return self.clock.offset

    @_offset.setter
    def _offset(self, value: float | None) -> None:
        self.clock.offset = value

    def _foreign_source(self, source) -> bool:
        """Whether a sample from ``source`` (the sending instance's id; None: it names none;
        UNTRACKED: no instance rule) is of another instance than the reference's: one that
        must confirm itself before it takes the reference over. Called only after the sample
        passed its value checks. A sample of the reference's own instance ends another's run."""
        if source is UNTRACKED:
            return False
        if source == self.source and (self._source_confirmed or source is not None):
            self._source_confirmed = True
            self._instance_run = (None, [])
            return False
        if source is None and self._source_confirmed:
            return False  # a sample that names no instance: the usual rules (clock, speed) judge it
        if self.stamp is None:  # no reference yet: this instance's first sample is it
            self.source, self._source_confirmed = source, True
            return False
        return True

    def _other_instance(
        self, t: float, source, received: float | None, reading: dict, increments=None
    ) -> Update:
        """A sample of another instance than the reference's (already value-checked). A
        restored reference its own instance has not continued yet gives way at once; a live one
        only to ``resync_samples`` consistent samples in a row of that one instance (increasing
        stamps within max_gap, one clock offset, plausible speeds between them), so samples
        naming ever new instances never disturb it. On the switch the pose is kept and, with
        positions, the run's own motion is integrated (its first sample is the reference)."""
        before = self.source or "without an instance id"
        name = source or "without an instance id"
        offset = None if received is None else t - received
        if not self._source_confirmed:
            self.source_restarted()
            self.source, self._source_confirmed = source, True
            self._offset = offset
            reason = (
                f"encoder source {name} is not the instance {before} the restored reference "
                f"belongs to: its first sample is the reference (the pose is kept)"
            )
            return replace(self._reference(t, reason=reason, **reading), source_changed=True)
        run_source, run = self._instance_run
        ref_name, value = next(iter(reading.items()))
        if run and run_source == source:
            last_t, last_offset, last_reading = run[-1]
            dt = t - last_t
            ok = 0 < dt <= self.cfg.max_gap and (
                offset is None
                or last_offset is None
                or abs(offset - last_offset) <= self.cfg.clock_tolerance
            )
            if ok and increments is not None:
                dr, dl = increments(last_reading)
                ok = not self._too_fast(dr / dt, dl / dt)
            if not ok:
                run = []
        else:
            run = []
        run.append((t, offset, value))
        self._instance_run = (source, run)
        n = self.cfg.resync_samples
        if len(run) < n:
            return self._reject(  # the fixed words first: one counter however many ids
                f"a sample of another encoder source instance than the reference's: {name} "
                f"(not {before}) is refused until {n} consistent samples confirm it "
                f"({len(run)}/{n})"
            )
        first_t, _, first_value = run[0]
        self.source_restarted()
        self.source, self._source_confirmed = source, True
        self._offset = offset
        reason = (
            f"encoder source {name} confirmed by {n} consistent samples: it takes the reference "
            f"over from the instance {before} (the pose is kept)"
        )
        if increments is not None:
            dr, dl = increments(first_value)
            run_dt = t - first_t
            if run_dt > 0 and not self._too_fast(dr / run_dt, dl / run_dt):
                self.stamp = float(first_t)
                setattr(self, ref_name, value)
                kind = "gap" if run_dt > self.cfg.max_gap else "ok"
                return replace(self._integrate(t, dr, dl, kind, reason), source_changed=True)
        return replace(self._reference(t, reason=reason, **reading), source_changed=True)

    def set_pose(self, x: float, y: float, yaw: float) -> None:
        """Move the estimate (like diff_drive's ~/set_odometry). The encoder reference is kept,
        so the next update integrates only the motion since the last sample: no spike."""
        for name, v in (("x", x), ("y", y), ("yaw", yaw)):
            if not math.isfinite(v):
                raise ValueError(f"{name}: must be finite, got {v!r}")
        for name, v in (("x", x), ("y", y)):  # what the state file could not hold
            if abs(v) > MAX_POSITION_M:
                raise ValueError(
                    f"{name}: {v:.6g} m is beyond {MAX_POSITION_M:g} m from the odom origin"
                )
        self.x, self.y, self.theta = float(x), float(y), float(wrap_angle(float(yaw)))
        self.cov6 = _ZERO6
        if self.gyro is not None:
            self.gyro.set_heading_variance(0.0)

    #: What survives a restart of the process (see snapshot / restore).
    _STATE = (
        "x",
        "y",
        "theta",
        "cov6",
        "stamp",
        "distance",
        "_ref_ticks",
        "_ref_angles",
        "_pending_speeds",
        "_offset",
        "source",
    )

    def snapshot(self) -> dict:
        """The state a restarted process needs to continue without a jump: the pose, its
        covariance, the last stamp and encoder reference, the stream's clock offset (and the
        gyro's bias, scale and their covariance)."""
        state = {name: getattr(self, name) for name in self._STATE}
        if self.gyro is not None:
            state["gyro"] = self.gyro.snapshot()
        return state

    def restore(self, state) -> None:
        """Continue from a snapshot (a dict, or an OdometryState already checked): every field
        is checked first and nothing is applied when one is wrong (StateFileError, a
        ValueError). The next sample of the instance the reference belongs to bridges the
        outage exactly (its increment from the saved reference); any other source's first
        sample is the reference; speeds across the outage are not bridged (a gap)."""
        from .state import OdometryState, validate_snapshot

        checked = state if isinstance(state, OdometryState) else validate_snapshot(state)
        if self.gyro is not None and checked.gyro is not None:
            self.gyro.restore(checked.gyro)  # checked: 19 finite values, so this cannot fail
        for name in self._STATE:
            setattr(self, name, getattr(checked, name))
        self.cov6 = tuple(float(v) for v in checked.cov6)
        self.theta = float(wrap_angle(self.theta))
        self.clock.forget_run()
        self._instance_run = (None, [])
        self._source_confirmed = False

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.x, self.y, self.theta

    @property
    def cov(self) -> np.ndarray:
        """3x3 covariance of (x, y, theta)."""
        return to_matrix(self.cov6)

    # --- inputs -----------------------------------------------------------------------------

    def update_ticks(
        self,
        t: float,
        ticks_right: int,
        ticks_left: int,
        received: float | None = None,
        source=UNTRACKED,
    ) -> Update:
        """Cumulative tick counters (they may wrap at encoder_counter_bits). ``received``
        (live only): when the sample arrived, s on the same epoch as the stamps. ``source``
        (live): the sending instance's id, None when it names none (see _other_instance)."""
        bits = self.encoder.encoder_counter_bits
        rad_per_tick = 2.0 * math.pi / self.encoder.ticks_per_revolution
        for name, value in (("right", ticks_right), ("left", ticks_left)):
            if bits and isinstance(value, int) and not (-(1 << (bits - 1)) <= value < (1 << bits)):
                return self._reject(f"{name} ticks {value} outside the {bits}-bit counter")

        def increments(ref):
            return (
                tick_difference(ticks_right, ref[0], bits) * rad_per_tick,
                tick_difference(ticks_left, ref[1], bits) * rad_per_tick,
            )

        return self._update_positions(
            t, "_ref_ticks", (ticks_right, ticks_left), int, increments, received, source
        )

    def update_angles(
        self,
        t: float,
        angle_right: float,
        angle_left: float,
        received: float | None = None,
        source=UNTRACKED,
    ) -> Update:
        """Cumulative wheel angles, rad (or wrapped to [-pi, pi] with wheel_angle_wrap)."""

        def increments(ref):
            dr, dl = angle_right - ref[0], angle_left - ref[1]
            if self.cfg.wheel_angle_wrap:
                return wrap_angle(float(dr)), wrap_angle(float(dl))
            return dr, dl

        return self._update_positions(
            t, "_ref_angles", (angle_right, angle_left), float, increments, received, source
        )

    def _update_positions(
        self, t, ref_name: str, reading, cast, increments, received: float | None, source
    ) -> Update:
        """The shared rule of position inputs: the first reading is the reference; a rejected
        sample leaves the reference alone, so the next accepted one carries its motion."""
        t = t + self.cfg.time_offset
        pre = self._check(t, *reading)
        if pre is not None:
            return pre
        reading = (cast(reading[0]), cast(reading[1]))
        if self._foreign_source(source):
            return self._other_instance(t, source, received, {ref_name: reading}, increments)
        has_reference = getattr(self, ref_name) is not None
        offset = self.clock.offset  # the reference's, before the clock may resync
        # one stamp never resets: a run of them that agrees is a restarted source
        verdict = self.clock.observe(t, received, {ref_name: reading}, ordered=has_reference)
        if verdict.kind != OK:
            counted_for = self._counted_for(source, received, offset)
            return self._clock_verdict(t, verdict, {ref_name: reading}, increments, counted_for)
        if not has_reference:
            return self._reference(t, **{ref_name: reading})
        kind, reason = classify_interval(t - self.stamp, self.cfg)
        if kind == "reject":
            return self._reject(reason)
        dr, dl = increments(getattr(self, ref_name))
        too_fast = self._too_fast(dr / (t - self.stamp), dl / (t - self.stamp))
        if too_fast:  # a counter reset, a glitch: never motion; a run of them is a new stream
            verdict = self.clock.candidate(t, received, too_fast, {ref_name: reading})
            counted_for = self._counted_for(source, received, offset)
            return self._clock_verdict(t, verdict, {ref_name: reading}, increments, counted_for)
        setattr(self, ref_name, reading)
        return self._integrate(t, dr, dl, kind, reason)

    def update_speeds(
        self,
        t: float,
        speed_right: float,
        speed_left: float,
        received: float | None = None,
        source=UNTRACKED,
    ) -> Update:
        """Wheel angular speeds, rad/s. With speed_applies_to = previous_interval the sample is
        the mean over (last stamp, t]; with next_interval it holds from t to the next sample."""
        t = t + self.cfg.time_offset
        pre = self._check(t, speed_right, speed_left)
        if pre is not None:
            return pre
        too_fast = self._too_fast(speed_right, speed_left)
        if too_fast:
            return self._reject(too_fast)
        if self._positions_run(t, source):
            return self._reject(
                "speeds alone in a stream of positions (ticks or angles): one reading a stream, "
                "its reference's (localisation.input auto)"
            )
        now = (float(speed_right), float(speed_left))
        if self._foreign_source(source):
            return self._other_instance(t, source, received, {"_pending_speeds": now})
        verdict = self.clock.observe(t, received, {"_pending_speeds": now})
        if verdict.kind != OK:  # one stamp never resets: a run of them is a restarted source
            return self._clock_verdict(t, verdict, {"_pending_speeds": now})
        if self.stamp is None:
            return self._reference(t, _pending_speeds=now)
        dt = t - self.stamp
        kind, reason = classify_interval(dt, self.cfg)
        if kind == "reject":
            return self._reject(reason)
        applied = now if self.cfg.speed_applies_to == "previous_interval" else self._pending_speeds
        self._pending_speeds = now
        self._ref_ticks = self._ref_angles = None  # see _reference
        if kind == "gap":  # no guess across a gap: restart the integration at t
            self.counters["gaps"] += 1
            self.clock.accept(t)
            return Update(Status.GAP_SKIPPED, reason, gap=True)
        return self._integrate(t, applied[0] * dt, applied[1] * dt, kind, reason)

    def update_twist(
        self, t: float, v: float, w: float, received: float | None = None, source=UNTRACKED
    ) -> Update:
        """Body twist (m/s, rad/s), for logs that only have that; through the wheel model so the
        noise model and the calibration apply the same way."""
        if not (math.isfinite(v) and math.isfinite(w)):
            return self._reject(f"non-finite twist ({v!r}, {w!r})")
        v, w = corrected_twist(v, w, self.cfg)
        wr, wl = self.kin.wheel_increment(v, w)
        return self.update_speeds(t, wr, wl, received, source)

    def add_gyro(
        self,
        t: float,
        rate: float,
        wheel_stamp: float | None = None,
        received: float | None = None,
    ) -> str:
        """One gyro yaw-rate sample (s, rad/s) on the wheels' clock (localisation.time_offset
        applies to it too: one robot, one clock); returns why it was refused, or ''.
        ``wheel_stamp``: the newest wheel stamp seen; ``received`` (live): when the sample
        arrived. Both check the gyro's clock against the wheels' (GyroHeadingFilter.add_gyro)."""
        if self.gyro is None:
            return "localisation.imu_fusion is off"
        off = self.cfg.time_offset
        reason = self.gyro.add_gyro(
            t + off,
            rate,
            None if wheel_stamp is None else wheel_stamp + off,
            received,
            self._offset if received is not None else None,
        )
        if reason:
            self.counters["gyro rejected"] += 1
        return reason

    # --- internals --------------------------------------------------------------------------

    def _positions_run(self, t: float, source) -> bool:
        """Whether the stream runs on positions (ticks or angles) at ``t``: a reference of them
        within max_gap, of this sample's instance (another's is the instance rule's). Speeds
        mixed into it counted their interval twice: integrated, then again by the next
        position reading from the old reference (+0.1 m in 5 s: an outside tester's)."""
        if (self._ref_ticks is None and self._ref_angles is None) or self.stamp is None:
            return False
        if source is not UNTRACKED and source is not None and source != self.source:
            return False
        return abs(t - self.stamp) <= self.cfg.max_gap

    def _check(self, t, a, b) -> Update | None:
        for name, value in (("stamp", t), ("right", a), ("left", b)):
            if value is None or not math.isfinite(value):
                return self._reject(f"{name} is not finite: {value!r}")
        return None

    def _too_fast(self, speed_right: float, speed_left: float) -> str:
        """The reason a wheel speed (rad/s) cannot be true, or ''."""
        limit = self.encoder.max_wheel_speed
        for name, speed in (("right", speed_right), ("left", speed_left)):
            if abs(speed) > limit:
                return (
                    f"implausible {name} wheel speed {speed:.4g} rad/s (max_wheel_speed {limit:g})"
                )
        return ""

    def _counted_for(self, source, received: float | None, offset: float | None) -> float | None:
        """s: how long the reference's own encoder instance has been counting since its
        reference sample, by the receipt clock (a sample of that instance, live, with a
        reference whose receipt time the stream's clock ``offset`` from before this sample
        gives); else None. A stepped clock does not restart a counter: a new instance id does."""
        if (
            received is None
            or source is UNTRACKED
            or source is None
            or source != self.source
            or self.stamp is None
            or offset is None
        ):
            return None
        return received - (self.stamp - offset)

    def _clock_verdict(
        self, t: float, verdict: Verdict, reading: dict, increments=None, counted_for=None
    ) -> Update:
        """A sample the stream's clock did not take as time (off the receipt clock, a jump back,
        too fast for its reference): refused, unless it completes a run of resync_samples that
        agree with each other (a restarted source, a new clock, stamps bunched by a stalled
        network): then the last becomes the reference and the pose is kept. With positions
        (``increments`` of a reading from a reference) the known motion is kept too: from the
        old reference if that is a plausible motion over the time between (only when the
        stamps are comparable: not a run off the receipt clock), else from the first sample of
        the run (a counter that restarted from 0). ``counted_for`` (s, see _counted_for): the
        reference's own instance counted on that long, so its readings are the motion since
        the reference whatever its stamps say (a clock stepped during a Wi-Fi drop)."""
        if verdict.kind == REFUSED:
            return self._reject(verdict.reason)
        same_clock = verdict.cause != OFF_CLOCK
        first_t, first_reading = verdict.first
        self.counters["resynchronised"] += 1
        reason = verdict.reason
        ((ref_name, value),) = reading.items() if increments is not None else ((None, None),)
        start = None
        if increments is not None:
            start = self._resync_start(
                ref_name,
                first_t,
                first_reading[ref_name],
                t,
                increments,
                same_clock,
                len_run=self.cfg.resync_samples,
                counted_for=counted_for,
            )
        if start is not None:
            start_t, start_reading = start
            dr, dl = increments(start_reading)
            self.stamp = float(start_t)
            setattr(self, ref_name, value)
            kind = "gap" if t - start_t > self.cfg.max_gap else "ok"
            update = self._integrate(t, dr, dl, kind, reason)
            self.counters["motion kept at resync"] += 1
            return Update(
                update.status,
                reason,
                gap=update.gap,
                resync=True,
                slip=update.slip,
                gyro_event=update.gyro_event,
                bias_jump=update.bias_jump,
            )
        update = self._reference(t, reason=reason, **reading)
        return Update(update.status, update.reason, resync=True)

    def _resync_start(
        self, ref_name, first_t, first_reading, t, increments, same_clock, len_run, counted_for
    ):
        """Where the known motion of a resync starts: the old reference when the readings ran
        on continuously from it (its jump to the run's first sample is no larger than the run's
        own steps, as when a stalled network bunches the stamps, or a plausible speed over the
        time between), else the run's first sample when the run itself is plausible (a counter
        that restarted from 0), else nowhere (the last sample is only the reference). When the
        reference's own instance counted on for ``counted_for`` s and its readings are a
        plausible motion over that time, they are the motion from the reference, over that
        time (by the receipt clock: its stamps are not comparable, or the drop left a jump)."""

        def size(d):
            return max(abs(d[0]), abs(d[1]))

        run = increments(first_reading)
        run_dt = t - first_t
        old = getattr(self, ref_name)
        if old is not None and self.stamp is not None:
            whole = increments(old)
            continuous = abs(size(whole) - size(run)) <= 2.0 * size(run) / max(len_run - 1, 1)
            if (
                same_clock
                and t > self.stamp
                and (
                    continuous
                    or not self._too_fast(whole[0] / (t - self.stamp), whole[1] / (t - self.stamp))
                )
            ):
                return self.stamp, old
            if (
                counted_for is not None
                and counted_for > 0
                and not (ref_name == "_ref_angles" and self.cfg.wheel_angle_wrap)
                # a counter that restarted with its clock (a device rebooted behind the same
                # bridge) reads nearer 0 than the old reference: never motion
                and size(increments(_ZERO[ref_name])) >= size(whole)
                and not self._too_fast(whole[0] / counted_for, whole[1] / counted_for)
            ):
                return t - counted_for, old
            if continuous and run_dt > 0:
                # the readings ran on from the old reference, whose stamp is not comparable
                # (a clock stepped ahead, a run off the receipt clock): the distance needs no
                # stamps, so it is kept, over the run's own time
                return first_t, old
        if run_dt > 0 and not self._too_fast(run[0] / run_dt, run[1] / run_dt):
            return first_t, first_reading
        return None

    def _reject(self, reason: str) -> Update:
        self.counters["rejected"] += 1
        return Update(Status.REJECTED, reason)

    def _reference(self, t, reason="", reset=False, **reading) -> Update:
        """Take this sample as the reference: its stamp, and its reading (one of _ref_ticks,
        _ref_angles, _pending_speeds)."""
        self.clock.accept(t)
        if "_pending_speeds" in reading:
            # the stream goes on in speeds: a position reading after them starts afresh (from
            # the old reference it would count the speeds' interval twice). Only a sample taken
            # does this: a refused one (another instance's, a stray stamp) leaves them alone.
            self._ref_ticks = self._ref_angles = None
        for name, value in reading.items():
            setattr(self, name, value)
        return Update(Status.REFERENCE, reason, reset=reset)

    def _integrate(self, t: float, dphi_r: float, dphi_l: float, kind: str, reason: str) -> Update:
        dt = t - self.stamp
        dphi_r, dphi_l = float(dphi_r), float(dphi_l)
        ds, dth = self.kin.body_increment(dphi_r, dphi_l)
        heading = None
        if self.gyro is not None:
            # the wheels' slip variance from their smoothed speeds, not this sample's |dphi|:
            # with ticks |dphi| carries the quantisation error itself, and weighting each sample
            # by its own error biases the gyro bias (by 0.0015 rad/s on the simulated square)
            a = 1.0 - math.exp(-dt / _SPEED_SMOOTHING_S)
            sr, sl = self._wheel_speed_smoothed
            sr, sl = sr + a * (abs(dphi_r) / dt - sr), sl + a * (abs(dphi_l) / dt - sl)
            self._wheel_speed_smoothed = (sr, sl)
            j10, j11 = self.kin.jacobian[2:]
            var_wheels = j10 * j10 * self.cfg.kr * sr * dt + j11 * j11 * self.cfg.kl * sl * dt
            heading = self.gyro.step(
                self.stamp,
                t,
                dth,
                var_wheels,
                self._heading_quantisation,
                wheels_moved=dphi_r != 0.0 or dphi_l != 0.0,
            )
            dth = heading.dtheta
        dx, dy, *jac = step_terms(self.theta, ds, dth, self.cfg.integration_method)
        q = step_noise(self.kin, jac, dphi_r, dphi_l, self.cfg.kr, self.cfg.kl)
        if kind == "gap":  # bridged from positions: the path's shape over it is unknown
            v = bridged_gap_variance(self.kin, dphi_r, dphi_l)
            q = (q[0] + v, q[1], q[2], q[3] + v, q[4], q[5])
        self.cov6 = propagate(self.cov6, dx, dy, q)
        if heading is not None:  # the heading variance is the filter's; correlations are kept
            self.cov6 = _with_heading_variance(self.cov6, self.gyro.heading_variance)
        self.x += dx
        self.y += dy
        self.theta = wrap_angle(self.theta + dth)
        self.wheel_angles = (self.wheel_angles[0] + dphi_r, self.wheel_angles[1] + dphi_l)
        self.wheel_speeds = (dphi_r / dt, dphi_l / dt)
        self.distance += abs(ds)
        window = self._window
        window.append((ds, dth, dt))
        if len(window) == 1:
            self.v, self.w = ds / dt, dth / dt
        else:
            sum_dt = sum(d for _, _, d in window)
            self.v = sum(a for a, _, _ in window) / sum_dt
            self.w = sum(b for _, b, _ in window) / sum_dt
        # (v, w) = J (dphi_r, dphi_l) / dt with N = diag(kr |dphi_r|, kl |dphi_l|)
        j00, j01, j10, j11 = self.kin.jacobian
        nr, nl = self.cfg.kr * abs(dphi_r) / (dt * dt), self.cfg.kl * abs(dphi_l) / (dt * dt)
        self.twist_cov3 = (
            j00 * j00 * nr + j01 * j01 * nl,
            j00 * j10 * nr + j01 * j11 * nl,
            j10 * j10 * nr + j11 * j11 * nl,
        )
        self.clock.accept(t)
        if kind == "gap":
            self.counters["gaps"] += 1
        self.counters["integrated"] += 1
        if heading is None:
            if not reason and kind != "gap":
                return _INTEGRATED  # the usual sample: no Update built (a frozen one: ~6 us)
            return Update(Status.INTEGRATED, reason, gap=kind == "gap")
        return Update(
            Status.INTEGRATED,
            reason,
            gap=kind == "gap",
            slip=heading.slip,
            gyro_event=heading.event,
            bias_jump=heading.bias_jump,
        )


_ZERO6 = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
#: the result of almost every sample, shared (Update is frozen)
_INTEGRATED = Update(Status.INTEGRATED)
_SPEED_SMOOTHING_S = 0.2  # s, time constant of the wheel speeds the gyro fusion weights by


def _with_heading_variance(cov6, variance: float):
    """cov6 with its heading variance replaced, the x-heading and y-heading terms scaled so the
    correlation coefficients (and positive semi-definiteness) stay: D cov D, D = diag(1, 1, f)."""
    xx, xy, xt, yy, yt, tt = cov6
    f = math.sqrt(variance / tt) if tt > 0 else 0.0
    return (xx, xy, xt * f, yy, yt * f, variance)


def integrate_samples(
    samples,
    kind: str,
    localisation: LocalisationParameters | None = None,
    kinematics: KinematicsParameters | None = None,
    gyro_samples=None,
):
    """(t, right, left) samples one by one through WheelOdometry: the per-sample engine of
    offline replay. With ``gyro_samples`` ((t, gz) pairs, stamp order) and imu_fusion = gyro, the
    two streams are paired by stamps as the live service pairs them (a wheel sample waits for
    the gyro, at most imu_max_delay). Returns a Trajectory of the accepted samples."""
    from ..trajectory import Trajectory
    from .gyro import GyroPairing

    odo = WheelOdometry(localisation, kinematics)
    update = {
        "ticks": odo.update_ticks,
        "angles": odo.update_angles,
        "speeds": odo.update_speeds,
        "twist": odo.update_twist,
    }[kind]
    cast = int if kind == "ticks" else float
    rows = []

    def integrate(sample) -> None:
        t, a, b = sample
        u = update(t, cast(a), cast(b))
        if u.status is not Status.REJECTED:  # odo.stamp: t on the reference's clock
            rows.append(
                (odo.stamp, odo.x, odo.y, odo.theta, odo.v, odo.w, odo.cov6, STATUS_CODE[u.status])
            )

    if odo.gyro is None or gyro_samples is None:
        for sample in samples:
            integrate(sample)
    else:
        pairing = GyroPairing(odo.gyro, odo.cfg.imu_max_delay)
        gyro = iter(gyro_samples)
        nxt = next(gyro, None)
        for sample in samples:
            # what the live service has received by the time this wheel sample is due: the gyro
            # up to its stamp plus the longest wait (a gyro that arrives later is not waited for)
            # (a gyro stamp far ahead of the wheels is offered now, when it would arrive, and
            # refused: it must not hold back the gyro samples after it)
            while nxt is not None and (
                nxt[0] <= sample[0] + odo.cfg.imu_max_delay
                or nxt[0] > sample[0] + odo.cfg.imu_max_delay + odo.cfg.clock_tolerance
            ):
                if not odo.add_gyro(*nxt, wheel_stamp=sample[0]):
                    for ready in pairing.offer_gyro():
                        integrate(ready)
                nxt = next(gyro, None)
            for ready in pairing.offer_wheels(sample[0], sample):
                integrate(ready)
        for ready in pairing.flush():  # the tail the gyro does not cover: wheels alone
            integrate(ready)
    if odo.gyro is not None:  # the filter's own counts: fused, slip rejected, wheels alone, lost
        odo.counters.update({f"gyro {name}": n for name, n in odo.gyro.counters.items()})
    if not rows:
        return Trajectory.concatenate([], odo.counters)
    cols = list(zip(*rows, strict=False))
    # the six distinct entries of each step, made 3x3 matrices at once (a matrix a sample
    # was a fifth of this engine's time)
    cov = np.ascontiguousarray(np.array(cols[6])[:, _SYMMETRIC_3X3]).reshape(-1, 3, 3)
    return Trajectory(
        *(np.array(c) for c in cols[:6]),
        cov,
        np.array(cols[7], dtype=np.uint8),
        odo.counters,
    )


#: where each entry of a symmetric 3x3 matrix is in its six (xx, xy, xt, yy, yt, tt)
_SYMMETRIC_3X3 = [0, 1, 2, 1, 3, 4, 2, 4, 5]
