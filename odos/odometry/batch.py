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
from .covariance import batch_covariance, step_noise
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
CHUNK = 1_000_000  # samples; longer segments are integrated in chunks so arrays stay in cache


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
        if kind == "reset":
            counters["resets"] += 1
            starts.append(len(keep))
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
    t, raw_r, raw_l = t[keep], raw_r[keep], raw_l[keep]
    parts = []
    bounds = list(starts) + [len(t)]
    x0, y0, th0 = cfg.initial_pose
    for a, b in zip(bounds[:-1], bounds[1:], strict=False):
        start, cov0 = (float(x0), float(y0), float(wrap_angle(float(th0)))), np.zeros((3, 3))
        step = CHUNK if cfg.velocity_rolling_window_size == 1 else b - a
        lo = a
        while True:
            # each chunk after the first starts at the previous chunk's last sample, which is
            # its reference: the increments, the held speed and the gap flag carry over exactly
            hi = min(lo + step, b)
            part = _segment(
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
            )
            if lo > a:
                part = part.drop_first()
            parts.append(part)
            if hi >= b:
                break
            start, cov0 = (part.x[-1], part.y[-1], part.theta[-1]), part.cov[-1]
            lo = hi - 1
    return Trajectory.concatenate(parts, counters)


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
) -> Trajectory:
    """Integrate from ``start`` (x, y, theta) with covariance ``cov0`` at the first sample, the
    reference."""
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
        sr, sl = raw_r.astype(float), raw_l.astype(float)
        if cfg.speed_applies_to == "next_interval":
            sr = np.concatenate([[0.0], sr[:-1]])
            sl = np.concatenate([[0.0], sl[:-1]])
        dtz = np.where(integrated, dt, 0.0)
        dr, dl = sr * dtz, sl * dtz
        skipped = gaps & integrated
        integrated &= ~skipped
        dr = np.where(skipped, 0.0, dr)
        dl = np.where(skipped, 0.0, dl)
    dr[0] = dl[0] = 0.0
    limit = encoder.max_wheel_speed
    with np.errstate(divide="ignore", invalid="ignore"):
        fast = (
            (np.abs(dr) > limit * dt) | (np.abs(dl) > limit * dt)
            if kind != "speeds"
            else (np.abs(raw_r.astype(float)) > limit) | (np.abs(raw_l.astype(float)) > limit)
        )
    if np.any(fast[integrated | (kind == "speeds")]):
        raise _NotVectorisable
    counters["gaps"] += int(np.count_nonzero(gaps[1:]))
    counters["integrated"] += int(np.count_nonzero(integrated))
    ds, dth = kin.body_increment(dr, dl)
    x0, y0, th0 = start
    theta_after = th0 + np.cumsum(dth)
    theta_before = np.concatenate([[th0], theta_after[:-1]])
    method = cfg.integration_method
    dx, dy, *jac = step_terms(theta_before, ds, dth, method)
    x = x0 + np.cumsum(dx)
    y = y0 + np.cumsum(dy)
    q = step_noise(kin, jac, dr, dl, cfg.kr, cfg.kl)
    cov = batch_covariance(x, y, q, cov0)  # the reference row (no increment) holds cov0
    # twist: mean over the last `window` integrated steps, held through other rows
    win = cfg.velocity_rolling_window_size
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
    status = np.where(integrated, STATUS_CODE[Status.INTEGRATED], STATUS_CODE[Status.GAP_SKIPPED])
    status = status.astype(np.uint8)
    status[0] = STATUS_CODE[Status.REFERENCE]
    return Trajectory(t, x, y, wrap_angle(theta_after), v, w, cov, status)
