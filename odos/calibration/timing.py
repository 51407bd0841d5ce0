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


def estimate_time_offset(
    log: WheelLog,
    truth: Trajectory,
    kin: KinematicsParameters,
    max_lag_s: float = 1.0,
    until_s: float | None = None,
) -> float:
    """The offset (s) to add to the log's stamps, within +-max_lag_s."""
    t, heading = yaw_rate_of_log(log, kin)
    start = max(t[0], truth.t.min()) + max_lag_s
    stop = min(t[-1], truth.t.max()) - max_lag_s
    if until_s is not None:
        stop = min(stop, t[0] + until_s)
    if stop - start < 20 * max_lag_s:
        raise CalibrationError(
            "too little overlap between the log and the reference to find their time offset"
        )
    grid = np.arange(start, stop, GRID_S)
    odo_rate = np.gradient(np.interp(grid, t, heading), GRID_S)
    order = np.argsort(truth.t)
    gt_heading = np.interp(grid, truth.t[order], np.unwrap(truth.theta[order]))
    # a moving average of 0.2 s on both rates: a motion capture's heading noise, differentiated at
    # 100 Hz, is several times the signal (MRCLAM's: 7x)
    kernel = np.ones(21) / 21
    gt_rate = np.convolve(np.gradient(gt_heading, GRID_S), kernel, mode="same")
    odo_rate = np.convolve(odo_rate, kernel, mode="same")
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
        frac = 0.0
    lag = (lags[k] + frac) * GRID_S  # the reference shows the motion `lag` s after the log
    if not math.isfinite(lag) or corr[k] < 0.2:
        raise CalibrationError(
            f"the odometry's yaw rate does not match the reference's at any "
            f"lag within +-{max_lag_s:g} s: drive turns, check the files"
        )
    return float(lag)
