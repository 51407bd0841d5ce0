"""The vectorised path for long logs: same kinematics, same step formulas, same stamp rules as
:class:`WheelOdometry`, evaluated with numpy over all samples at once.

The result agrees with feeding the samples one by one to WheelOdometry (within 1e-9 m on the
pose; tests check it). Rows are the samples WheelOdometry accepts (references, integrated steps
and skipped gaps); rejected samples are left out and counted.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from ..trajectory import Trajectory
from .covariance import (
    COVARIANCE_COMPLEX_ROWS,
    COVARIANCE_REAL_ROWS,
    batch_covariance,
    body_noise,
    bridged_gap_variance,
)
from .encoders import tick_increments
from .integration import STEP_TERMS_ROWS, step_terms, wrap_angle
from .kinematics import DiffDriveKinematics
from .parameters import KinematicsParameters, LocalisationParameters
from .wheel_odometry import (
    STATUS_CODE,
    Status,
    classify_interval,
    corrected_twist,
    integrate_samples,
)


class _NotVectorisable(Exception):
    """The log holds a glitch whose rule is sequential (an implausible increment of a wheel
    position, a counter value outside its width, a backwards time jump, ...): the per-sample
    engine integrates it, with the same result by construction."""


INPUT_KINDS = ("ticks", "angles", "speeds", "twist")
#: samples per chunk: the scratch arrays (about 40 rows of a chunk) stay in the caches, and the
#: Python cost of a chunk (about 120 numpy calls) stays below 10 ns a sample
CHUNK = 1 << 14


def _all_finite(*columns) -> bool:
    """Every value finite: one sum per column (a NaN or an infinity makes the sum non-finite;
    a finite sum that overflowed only sends the log to the exact check)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return all(np.isfinite(np.sum(c, dtype=float)) for c in columns)


def _accept(t: np.ndarray, cfg: LocalisationParameters, counters: Counter):
    """Which samples are accepted (None: all): the rules of classify_interval, applied in
    order. Only the few samples around a bad stamp
    are walked one by one; the stretches between them are taken whole."""
    if len(t) < 2:
        return None
    shortest = math.inf  # the shortest interval, from slices (no full-size array of them)
    part = np.empty(min(len(t) - 1, 1 << 20))
    for lo in range(0, len(t) - 1, len(part)):
        hi = min(lo + len(part), len(t) - 1)
        shortest = min(
            shortest, np.subtract(t[lo + 1 : hi + 1], t[lo:hi], out=part[: hi - lo]).min()
        )
    if shortest > 0 and shortest >= cfg.min_dt:
        return None
    dt = np.diff(t)
    ok = (dt > 0) & (dt >= cfg.min_dt)
    keep = np.ones(len(t), dtype=bool)
    todo = np.flatnonzero(~ok) + 1  # samples whose interval to the one before is bad
    done = 0  # samples before this one are decided
    last = 0.0
    for i in todo.tolist():
        if i < done:
            continue
        last = t[i - 1] if keep[i - 1] else last
        j = i
        while j < len(t):
            kind, _ = classify_interval(t[j] - last, cfg)
            if kind == "reset":  # a jump back: its resync rule is sequential
                raise _NotVectorisable
            if kind == "reject":
                counters["rejected"] += 1
                keep[j] = False
            else:
                last = t[j]
                if j + 1 >= len(t) or ok[j]:  # the next interval is good again: back to whole
                    break
            j += 1
        done = j + 1
    return keep


def integrate_batch(
    t,
    right,
    left,
    kind: str,
    localisation: LocalisationParameters | None = None,
    kinematics: KinematicsParameters | None = None,
) -> Trajectory:
    """Integrate a whole log. ``kind``: ticks, angles (cumulative, rad), speeds (rad/s) or twist
    (right = v in m/s, left = w in rad/s)."""
    cfg = localisation or LocalisationParameters()
    encoder = kinematics or KinematicsParameters()
    try:
        return _integrate_batch(t, right, left, kind, cfg, encoder)
    except _NotVectorisable:
        samples = zip(
            np.asarray(t, dtype=float).tolist(),
            np.asarray(right).tolist(),
            np.asarray(left).tolist(),
            strict=False,
        )
        return integrate_samples(samples, kind, cfg, encoder)


def _check_counters(raw_r, raw_l, encoder: KinematicsParameters) -> None:
    bits = encoder.encoder_counter_bits
    if (
        bits
        and len(raw_r)
        and (
            min(raw_r.min(), raw_l.min()) < -(1 << (bits - 1))
            or (bits < 64 and max(raw_r.max(), raw_l.max()) >= 1 << bits)
        )
    ):
        raise _NotVectorisable  # a value the counter cannot hold


def _steps(raw_r, raw_l, t, lo: int, hi: int, kind: str, cfg, encoder, work: _Work):
    """Steps lo .. hi - 1 (from sample j to j + 1) into the scratch rows: the wheel angle
    increments (rad), the intervals (s), and the gaps among them (indices from lo, or None);
    with speeds a gap's interval integrates nothing."""
    m = hi - lo
    dr, dl, dt, tmp = work.steps[:, :m]
    np.subtract(t[lo + 1 : hi + 1], t[lo:hi], out=dt)
    gaps = np.flatnonzero(dt > cfg.max_gap) if dt.max() > cfg.max_gap else None
    if kind == "speeds":  # each interval takes the speed of its end (or, for commands, its start)
        at = slice(lo, hi) if cfg.speed_applies_to == "next_interval" else slice(lo + 1, hi + 1)
        np.multiply(raw_r[at], dt, out=dr)
        np.multiply(raw_l[at], dt, out=dl)
        if gaps is not None:
            dr[gaps] = 0.0
            dl[gaps] = 0.0
        return dr, dl, dt, gaps
    if kind == "ticks":
        scale = 2.0 * math.pi / encoder.ticks_per_revolution
        np.multiply(
            tick_increments(raw_r[lo : hi + 1], encoder.encoder_counter_bits), scale, out=dr
        )
        np.multiply(
            tick_increments(raw_l[lo : hi + 1], encoder.encoder_counter_bits), scale, out=dl
        )
    else:  # angles
        np.subtract(raw_r[lo + 1 : hi + 1], raw_r[lo:hi], out=dr)
        np.subtract(raw_l[lo + 1 : hi + 1], raw_l[lo:hi], out=dl)
        if cfg.wheel_angle_wrap:
            wrap_angle(dr, out=dr)
            wrap_angle(dl, out=dl)
    limit = np.multiply(dt, encoder.max_wheel_speed, out=tmp)
    for d in (dr, dl):  # |d| > limit, as |d| - limit > 0: no boolean array
        if np.subtract(np.abs(d, out=work.body[0, :m]), limit, out=work.body[0, :m]).max() > 0:
            raise _NotVectorisable
    return dr, dl, dt, gaps


def _integrate_batch(
    t, right, left, kind: str, cfg: LocalisationParameters, encoder: KinematicsParameters
) -> Trajectory:
    kin = DiffDriveKinematics(encoder)
    if kind not in INPUT_KINDS:
        raise ValueError(f"kind: {kind!r} is not one of {', '.join(INPUT_KINDS)}")
    t = np.asarray(t, dtype=float)
    if cfg.time_offset:  # else the result's stamps are the log's own array (no copy)
        t = t + cfg.time_offset
    raw_r = np.asarray(right)
    raw_l = np.asarray(left)
    counters: Counter = Counter()
    if not _all_finite(t, raw_r, raw_l):
        finite = np.isfinite(t) & np.isfinite(raw_r) & np.isfinite(raw_l)
        counters["rejected"] += int(np.count_nonzero(~finite))
        t, raw_r, raw_l = t[finite], raw_r[finite], raw_l[finite]
    if kind == "twist":
        v, w = corrected_twist(np.asarray(raw_r, float), np.asarray(raw_l, float), cfg)
        raw_r, raw_l = kin.wheel_increment(v, w)
        kind = "speeds"
    limit = encoder.max_wheel_speed
    if (
        kind == "speeds"
        and len(t)
        and max(raw_r.max(), raw_l.max(), -raw_r.min(), -raw_l.min()) > limit
    ):
        # a wheel faster than any motor: the sample is refused before its stamp is looked at,
        # as WheelOdometry.update_speeds refuses it
        plausible = (np.abs(raw_r) <= limit) & (np.abs(raw_l) <= limit)
        counters["rejected"] += int(np.count_nonzero(~plausible))
        t, raw_r, raw_l = t[plausible], raw_r[plausible], raw_l[plausible]
    keep = _accept(t, cfg, counters)
    if keep is not None:
        t, raw_r, raw_l = t[keep], raw_r[keep], raw_l[keep]
    n = len(t)
    if kind == "ticks":
        _check_counters(raw_r, raw_l, encoder)
    # every row is written once into its place (no per-chunk Trajectory, no concatenate copy)
    out = Trajectory(
        t,
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty((n, 3, 3)),
        np.full(n, STATUS_CODE[Status.INTEGRATED], dtype=np.uint8),
        counters,
    )
    counters["gaps"] += 0
    counters["integrated"] += 0
    if n == 0:
        return out
    x0, y0, th0 = cfg.initial_pose
    out.x[0], out.y[0], out.theta[0] = x0, y0, wrap_angle(float(th0))
    out.v[0] = out.w[0] = 0.0
    out.cov[0] = 0.0
    out.status[0] = STATUS_CODE[Status.REFERENCE]
    work = _Work(min(CHUNK, n - 1))
    skipped = []  # speeds: the steps across a gap, which integrate nothing
    lo = 0  # each chunk starts at the previous chunk's last row, its reference
    while lo < n - 1:
        hi = min(lo + CHUNK, n - 1)  # steps lo .. hi - 1 lead to rows lo + 1 .. hi
        dr, dl, dt, gaps = _steps(raw_r, raw_l, t, lo, hi, kind, cfg, encoder, work)
        extra = None
        if gaps is not None:
            counters["gaps"] += len(gaps)
            if kind == "speeds":
                skipped.append(gaps + lo)
            else:  # bridged gaps: the path's shape over them is unknown
                extra = gaps, bridged_gap_variance(kin, dr[gaps], dl[gaps])
        _chunk(dr, dl, dt, cfg, kin, extra, work, out, lo)
        lo = hi
    skipped = np.concatenate(skipped) if skipped else None
    counters["integrated"] += n - 1 - (0 if skipped is None else len(skipped))
    integrated = None
    if skipped is not None:
        out.status[skipped + 1] = STATUS_CODE[Status.GAP_SKIPPED]
        integrated = out.status == STATUS_CODE[Status.INTEGRATED]
    win = cfg.velocity_rolling_window_size
    if win > 1:  # the twist is the mean over the last win integrated steps
        if integrated is None:
            integrated = out.status == STATUS_CODE[Status.INTEGRATED]
        dt = np.concatenate([[0.0], np.diff(t)])
        # each step's ds and dtheta, back from its rates (a skipped step's are 0)
        out.v[:], out.w[:] = _window_rates(out.v * dt, out.w * dt, dt, integrated, win)
    elif integrated is not None:  # the rows that integrate nothing hold the last step's twist
        last = np.maximum.accumulate(np.where(integrated, np.arange(n), -1))
        valid = last >= 0
        out.v[:] = np.where(valid, out.v[last], 0.0)
        out.w[:] = np.where(valid, out.w[last], 0.0)
    return out


class _Work:
    """The scratch arrays of one chunk, allocated once per log and reused by every chunk: a
    fresh temporary per operation costs more than the arithmetic (this machine's allocator
    hands freed memory back to the kernel, and every page is faulted in again: the covariance
    of a chunk took 330 ns a sample that way, 72 with its memory kept)."""

    def __init__(self, steps: int):
        m = steps + 1
        self.pos = np.empty(m, complex)  # x + i y relative to the reference: one cumsum for two
        self.heading = np.empty(m)
        self.terms = np.empty((STEP_TERMS_ROWS - 2, steps))  # dx, dy go straight into pos
        self.noise = np.empty((5, steps))
        self.cov = (
            np.empty((COVARIANCE_COMPLEX_ROWS, m), complex),
            np.empty((COVARIANCE_REAL_ROWS, m)),
        )
        self.body = np.empty((3, steps))
        self.steps = np.empty((4, steps))  # dr, dl, dt and scratch


def _chunk(dr, dl, dt, cfg, kin, extra, work: _Work, out: Trajectory, lo: int) -> None:
    """Integrate the steps ``dr``, ``dl`` (wheel angle increments, rad) over ``dt`` from row
    ``lo`` of ``out`` (the reference: its pose and covariance are already written) into rows
    lo + 1 .. lo + len(dr). ``extra``: (step indices, variance) of bridged gaps."""
    m = len(dr)
    rows = slice(lo + 1, lo + m + 1)
    sr, sl, ds = work.body[:, :m]
    # body_increment, with its operations into the scratch rows
    np.multiply(dr, kin.right_radius, out=sr)
    np.multiply(dl, kin.left_radius, out=sl)
    np.add(sr, sl, out=ds)
    ds *= 0.5
    dth = np.subtract(sr, sl, out=sr)
    dth /= kin.separation
    heading = work.heading[: m + 1]  # the heading before each step, and after the last
    heading[0] = out.theta[lo]
    heading[1:] = dth
    np.cumsum(heading, out=heading)
    pos = work.pos[: m + 1]
    pos[0] = 0.0
    terms = [pos.real[1:], pos.imag[1:], *work.terms[:, :m]]
    _, _, *jac = step_terms(heading[:-1], ds, dth, cfg.integration_method, terms)
    noise = body_noise(kin, dr, dl, cfg.kr, cfg.kl, work.noise[:, :m])
    np.cumsum(pos, out=pos)
    np.add(pos.real[1:], out.x[lo], out=out.x[rows])
    np.add(pos.imag[1:], out.y[lo], out=out.y[rows])
    cov = out.cov[lo : lo + m + 1]
    batch_covariance(
        pos.real, pos.imag, jac, noise, cov[0].copy(), out=cov, skip=1, work=work.cov, extra=extra
    )
    np.divide(ds, dt, out=out.v[rows])
    np.divide(dth, dt, out=out.w[rows])
    wrap_angle(heading[1:], out=out.theta[rows])


def _window_rates(ds, dth, dt, integrated, win: int):
    """(v, w): the mean over the last ``win`` integrated steps, held through other rows."""
    n = len(ds)
    idx = np.flatnonzero(integrated)
    v = np.zeros(n)
    w = np.zeros(n)
    if len(idx):
        cs = [np.concatenate([[0.0], np.cumsum(arr[idx])]) for arr in (ds, dth, dt)]
        k = np.arange(1, len(idx) + 1)
        lo = np.maximum(k - win, 0)
        sums = [c[k] - c[lo] for c in cs]
        last = np.maximum.accumulate(np.where(integrated, np.arange(n), -1))
        pos = np.searchsorted(idx, last)  # which integrated step each row holds
        valid = last >= 0
        v[valid] = (sums[0] / sums[2])[pos[valid]]
        w[valid] = (sums[1] / sums[2])[pos[valid]]
    return v, w
