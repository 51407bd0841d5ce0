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
from .covariance import batch_covariance, bridged_gap_variance, step_noise
from .encoders import tick_increments
from .integration import step_terms, wrap_angle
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
    """The log holds a glitch whose rule is sequential (an implausible wheel speed, a counter
    value outside its width, ...): the per-sample engine integrates it, with the same result by
    construction."""


INPUT_KINDS = ("ticks", "angles", "speeds", "twist")
CHUNK = 1 << 15  # samples; segments are integrated in chunks so the temporaries stay in cache


def _accept(t: np.ndarray, cfg: LocalisationParameters, counters: Counter):
    """Indices of accepted samples, where each segment starts (after a reset) and which
    intervals are gaps: the rules of classify_interval, applied in order."""
    dt = np.diff(t)
    if len(t) < 2 or (np.all(dt > 0) and np.all(dt >= cfg.min_dt)):
        return np.arange(len(t)), [0], np.concatenate([[False], dt > cfg.max_gap])
    keep, starts, gaps = [0], [0], [False]
    last = t[0]
    for i in range(1, len(t)):  # only for logs with bad stamps; most logs take the line above
        kind, _ = classify_interval(t[i] - last, cfg)
        if kind == "reject":
            counters["rejected"] += 1
            continue
        if kind == "reset":  # a jump back: its resync rule is sequential
            raise _NotVectorisable
        keep.append(i)
        gaps.append(kind == "gap" and len(keep) - 1 != starts[-1])
        last = t[i]
    return np.asarray(keep), starts, np.asarray(gaps)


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


def _integrate_batch(
    t, right, left, kind: str, cfg: LocalisationParameters, encoder: KinematicsParameters
) -> Trajectory:
    kin = DiffDriveKinematics(encoder)
    t = np.asarray(t, dtype=float) + cfg.time_offset
    if kind not in INPUT_KINDS:
        raise ValueError(f"kind: {kind!r} is not one of {', '.join(INPUT_KINDS)}")
    t = np.asarray(t, dtype=float)
    raw_r = np.asarray(right)
    raw_l = np.asarray(left)
    counters: Counter = Counter()
    finite = np.isfinite(t) & np.isfinite(raw_r.astype(float)) & np.isfinite(raw_l.astype(float))
    counters["rejected"] += int(np.count_nonzero(~finite))
    t, raw_r, raw_l = t[finite], raw_r[finite], raw_l[finite]
    if kind == "twist":
        v, w = corrected_twist(raw_r.astype(float), raw_l.astype(float), cfg)
        raw_r, raw_l = kin.wheel_increment(v, w)
        kind = "speeds"
    keep, starts, gaps = _accept(t, cfg, counters)
    if len(keep) != len(t):
        t, raw_r, raw_l = t[keep], raw_r[keep], raw_l[keep]
    n = len(t)
    # every row is written once into its place (no per-chunk Trajectory, no concatenate copy)
    out = Trajectory(
        t,
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty(n),
        np.empty((n, 3, 3)),
        np.empty(n, dtype=np.uint8),
        counters,
    )
    bounds = list(starts) + [n]
    x0, y0, th0 = cfg.initial_pose
    for a, b in zip(bounds[:-1], bounds[1:], strict=False):
        start, cov0 = (float(x0), float(y0), float(wrap_angle(float(th0)))), np.zeros((3, 3))
        step = CHUNK if cfg.velocity_rolling_window_size == 1 else b - a
        lo = a
        while True:
            # each chunk after the first starts at the previous chunk's last sample, which is
            # its reference: the increments, the held speed and the gap flag carry over exactly;
            # that reference row was written by the chunk before and is not written again
            hi = min(lo + step, b)
            _segment(
                t[lo:hi],
                raw_r[lo:hi],
                raw_l[lo:hi],
                gaps[lo:hi],
                kind,
                cfg,
                encoder,
                kin,
                counters,
                start,
                cov0,
                out.select(slice(lo, hi)),
                lo > a,
            )
            if hi >= b:
                break
            start, cov0 = (out.x[hi - 1], out.y[hi - 1], out.theta[hi - 1]), out.cov[hi - 1]
            cov0 = cov0.copy()
            lo = hi - 1
    return out


def _segment(
    t,
    raw_r,
    raw_l,
    gaps,
    kind,
    cfg: LocalisationParameters,
    encoder: KinematicsParameters,
    kin: DiffDriveKinematics,
    counters: Counter,
    start: tuple[float, float, float],
    cov0: np.ndarray,
    out: Trajectory,
    continued: bool,
) -> None:
    """Integrate from ``start`` (x, y, theta) with covariance ``cov0`` at the first sample, the
    reference, into the rows of ``out`` (views of the whole result; ``continued``: the first
    row is the previous chunk's last, already written, and its counts are not taken again)."""
    n = len(t)
    dt = np.concatenate([[np.inf], np.diff(t)])
    integrated = np.ones(n, dtype=bool)
    integrated[0] = False
    if kind == "ticks":
        bits = encoder.encoder_counter_bits
        if bits and (
            np.any(raw_r < -(1 << (bits - 1)))
            or np.any(raw_l < -(1 << (bits - 1)))
            or (bits < 64 and (np.any(raw_r >= 1 << bits) or np.any(raw_l >= 1 << bits)))
        ):
            raise _NotVectorisable
        d = tick_increments(raw_r, bits), tick_increments(raw_l, bits)
        scale = 2.0 * math.pi / encoder.ticks_per_revolution
        dr, dl = (np.concatenate([[0.0], x * scale]) for x in d)
    elif kind == "angles":
        dr = np.concatenate([[0.0], np.diff(raw_r.astype(float))])
        dl = np.concatenate([[0.0], np.diff(raw_l.astype(float))])
        if cfg.wheel_angle_wrap:
            dr, dl = wrap_angle(dr), wrap_angle(dl)
    else:  # speeds
        sr, sl = np.asarray(raw_r, dtype=float), np.asarray(raw_l, dtype=float)
        if cfg.speed_applies_to == "next_interval":
            sr = np.concatenate([[0.0], sr[:-1]])
            sl = np.concatenate([[0.0], sl[:-1]])
        dtz = dt.copy()
        dtz[0] = 0.0
        dr, dl = sr * dtz, sl * dtz
        skipped = gaps & integrated
        if skipped.any():  # a gap's interval integrates nothing
            integrated &= ~skipped
            dr = np.where(skipped, 0.0, dr)
            dl = np.where(skipped, 0.0, dl)
    dr[0] = dl[0] = 0.0
    limit = encoder.max_wheel_speed
    if kind == "speeds":
        fast = (np.abs(np.asarray(raw_r, dtype=float)) > limit) | (
            np.abs(np.asarray(raw_l, dtype=float)) > limit
        )
        if fast.any():
            raise _NotVectorisable
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            fast = (np.abs(dr) > limit * dt) | (np.abs(dl) > limit * dt)
        if np.any(fast[integrated]):
            raise _NotVectorisable
    counters["gaps"] += int(np.count_nonzero(gaps[1:]))
    counters["integrated"] += int(np.count_nonzero(integrated))
    ds, dth = kin.body_increment(dr, dl)
    x0, y0, th0 = start
    theta_after = th0 + np.cumsum(dth)
    theta_before = np.concatenate([[th0], theta_after[:-1]])
    method = cfg.integration_method
    dx, dy, *jac = step_terms(theta_before, ds, dth, method)
    x = np.cumsum(dx, out=out.x)
    x += x0
    y = np.cumsum(dy, out=out.y)
    y += y0
    q = step_noise(kin, jac, dr, dl, cfg.kr, cfg.kl)
    if kind != "speeds" and gaps[1:].any():  # bridged gaps: the path's shape is unknown
        extra = np.where(gaps & integrated, bridged_gap_variance(kin, dr, dl), 0.0)
        q = (q[0] + extra, q[1], q[2], q[3] + extra, q[4], q[5])
    first = 1 if continued else 0
    # the reference row (no increment) holds cov0
    batch_covariance(x, y, q, cov0, out=out.cov, skip=first)
    # twist: mean over the last `window` integrated steps, held through other rows
    win = cfg.velocity_rolling_window_size
    if win == 1:  # the mean over one step is that step's rate: no prefix sums needed
        v, w = _held_rates(ds, dth, dt, integrated)
    else:
        v, w = _window_rates(ds, dth, dt, integrated, win)
    status = np.where(integrated, STATUS_CODE[Status.INTEGRATED], STATUS_CODE[Status.GAP_SKIPPED])
    status[0] = STATUS_CODE[Status.REFERENCE]
    out.theta[first:] = wrap_angle(theta_after[first:])
    out.v[first:], out.w[first:], out.status[first:] = v[first:], w[first:], status[first:]


def _held_rates(ds, dth, dt, integrated):
    """(v, w) of each integrated step, held through the rows that integrate nothing (0 before
    the first integrated step)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        v, w = ds / dt, dth / dt
    if integrated[1:].all():  # the usual log: every row after the reference integrates
        v[0] = w[0] = 0.0
        return v, w
    last = np.maximum.accumulate(np.where(integrated, np.arange(len(ds)), -1))
    valid = last >= 0
    return np.where(valid, v[last], 0.0), np.where(valid, w[last], 0.0)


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
