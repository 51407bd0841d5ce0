"""The time offset between a wheel (or command) log and its pose reference: the lag that best
aligns the odometry's yaw rate with the reference's (normalised cross-correlation, parabolic
sub-sample peak), as calibration.md describes. ``time_offset`` is what is added to the wheel
stamps: wheel stamp + offset = reference stamp of the same motion."""

from __future__ import annotations

import math

import numpy as np

from ..odometry import DiffDriveKinematics, KinematicsParameters
from ..trajectory import Trajectory, WheelLog
from .wheels import CalibrationError, wheel_increments

GRID_S = 0.01  # s


def yaw_rate_of_log(log: WheelLog, kin: KinematicsParameters) -> tuple[np.ndarray, np.ndarray]:
    """(t, cumulative heading change, rad) of a wheel or body-twist log."""
    t = np.asarray(log.t, dtype=float)
    if log.kind == "twist":
        heading = np.concatenate([[0.0], np.cumsum(log.left[:-1] * np.diff(t))])
        return t, heading
    t, dr, dl = wheel_increments(log, kin)
    _, dth = DiffDriveKinematics(kin).body_increment(dr, dl)
    return t, np.cumsum(dth)


#: The lag search needs this many times its half-width of data (the correlation's peak must
#: stand out of what shifting it moves past the ends), plus the half-width at each end.
SPAN_PER_LAG = 20
#: The narrowest lag search odos makes (s): below it a clock offset is not worth finding.
MIN_LAG_S = 0.25
#: The reference's yaw rate must spread at least this much (rad/s) for its turns to time it.
MIN_TURN_RATE = 0.05


def needed_for_offset(max_lag_s: float = 1.0) -> float:
    """Seconds of data (with turns) the offset search over +-max_lag_s needs."""
    return (SPAN_PER_LAG + 2) * max_lag_s


def estimate_time_offset(
    log: WheelLog,
    truth: Trajectory,
    kin: KinematicsParameters,
    max_lag_s: float = 1.0,
    until_s: float | None = None,
) -> float:
    """The offset (s) to add to the log's stamps, within +-max_lag_s, from the log's first
    ``until_s`` seconds (its fitted part). A shorter part narrows the search (down to
    +-MIN_LAG_S) rather than fail; the error says which of the two (the fitted part or the
    overlap of log and reference) is too short, and what it needs."""
    t, heading = yaw_rate_of_log(log, kin)
    lo, hi = max(t[0], truth.t.min()), min(t[-1], truth.t.max())
    limit = "overlap of the log and the reference"
    if until_s is not None and t[0] + until_s < hi:
        hi, limit = t[0] + until_s, "fitted part"
    span = hi - lo
    max_lag_s = min(max_lag_s, span / (SPAN_PER_LAG + 2))
    if max_lag_s < MIN_LAG_S:
        raise CalibrationError(
            f"the {limit} is {max(span, 0.0):.1f} s; finding the time offset needs at least "
            f"{needed_for_offset(MIN_LAG_S):.1f} s with turns (+-{MIN_LAG_S:g} s searched; "
            f"{needed_for_offset(1.0):.0f} s for +-1 s)"
        )
    start, stop = lo + max_lag_s, hi - max_lag_s
    grid = np.arange(start, stop, GRID_S)
    odo_rate = np.gradient(np.interp(grid, t, heading), GRID_S)
    order = np.argsort(truth.t)
    gt_heading = np.interp(grid, truth.t[order], np.unwrap(truth.theta[order]))
    # a moving average of 0.2 s on both rates: a motion capture's heading noise, differentiated at
    # 100 Hz, is several times the signal (MRCLAM's: 7x)
    kernel = np.ones(21) / 21
    gt_rate = np.convolve(np.gradient(gt_heading, GRID_S), kernel, mode="same")
    odo_rate = np.convolve(odo_rate, kernel, mode="same")
    if float(np.std(gt_rate)) < MIN_TURN_RATE:
        raise CalibrationError(
            f"the robot hardly turns in the {limit} (yaw rate spread {np.std(gt_rate):.3f} "
            f"rad/s): finding the time offset needs turns (>= {MIN_TURN_RATE:g} rad/s spread)"
        )
    a = (odo_rate - odo_rate.mean()) / (odo_rate.std() or 1.0)
    b = (gt_rate - gt_rate.mean()) / (gt_rate.std() or 1.0)
    lags = np.arange(-int(max_lag_s / GRID_S), int(max_lag_s / GRID_S) + 1)
    n = len(a)
    corr = np.array(
        [
            np.dot(a[max(0, -k) : n - max(0, k)], b[max(0, k) : n - max(0, -k)]) / (n - abs(k))
            for k in lags
        ]
    )
    k = int(np.argmax(corr))
    if 0 < k < len(lags) - 1:  # parabola through the peak and its neighbours
        y0, y1, y2 = corr[k - 1], corr[k], corr[k + 1]
        denom = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / denom if denom else 0.0
    else:
        raise CalibrationError(
            f"the best lag is at the edge of the +-{max_lag_s:.2f} s searched in the {limit} "
            f"({span:.1f} s): the offset may lie beyond it (a longer part searches wider)"
        )
    lag = (lags[k] + frac) * GRID_S  # the reference shows the motion `lag` s after the log
    if not math.isfinite(lag) or corr[k] < 0.2:
        raise CalibrationError(
            f"the odometry's yaw rate does not match the reference's at any "
            f"lag within +-{max_lag_s:g} s: drive turns, check the files"
        )
    return float(lag)


def refine_time_offset(
    log: WheelLog,
    truth: Trajectory,
    kin: KinematicsParameters,
    offset: float,
    until_s: float,
    span_s: float = 0.03,
) -> float:
    """The offset that makes the (calibrated) wheels' heading changes over 1 s windows best
    match the reference's, searched within +-span_s of ``offset`` (1 ms steps, parabolic
    minimum): the cross-correlation's 0.2 s smoothing leaves a few ms; the residual, with the
    multipliers known, does not."""
    t, heading = yaw_rate_of_log(log, kin)
    keep = t <= t[0] + until_s
    t, heading = t[keep], heading[keep]
    order = np.argsort(truth.t)
    gt_t, gt_yaw = truth.t[order], np.unwrap(truth.theta[order])
    lags = offset + np.arange(-span_s, span_s + 1e-9, 0.001)
    cost = []
    for lag in lags:
        ts = t + lag
        inside = (ts >= gt_t[0]) & (ts <= gt_t[-1])
        grid = np.arange(ts[inside][0], ts[inside][-1], 1.0)
        if len(grid) < 4:
            return offset
        wheel = np.interp(grid, ts, heading)
        ref = np.interp(grid, gt_t, gt_yaw)
        r = np.diff(ref) - np.diff(wheel)
        cost.append(float(np.mean((r - r.mean()) ** 2)))
    k = int(np.argmin(cost))
    if 0 < k < len(lags) - 1:
        y0, y1, y2 = cost[k - 1], cost[k], cost[k + 1]
        denom = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / denom if denom > 0 else 0.0
        return float(lags[k] + frac * 0.001)
    return float(lags[k])
