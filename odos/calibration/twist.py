"""Calibrating a body-twist log (t, v, w): scale and bias of v and of w, from windowed
integrals against a pose reference. Regressing increments integrated over windows (heading
change; distance along the mid-step heading), not rates: rate-domain least squares is biased
low by the robot's dynamics (calibration.md: 0.953 found for a true 0.96, 0.9595 so)."""

from __future__ import annotations

import numpy as np

from ..odometry import (
    DiffDriveKinematics,
    KinematicsParameters,
    LocalisationParameters,
    corrected_twist,
)
from ..trajectory import Trajectory, WheelLog, interpolate_pose
from .wheels import MAX_CONDITION, CalibrationError, Estimate, _lstsq, _windows


def calibrate_twist(
    log: WheelLog,
    truth: Trajectory,
    local: LocalisationParameters,
    fit_until_s: float,
    window_s: float = 4.0,
) -> dict[str, Estimate]:
    """``linear_scale``, ``linear_bias`` (m/s), ``angular_scale``, ``angular_bias`` (rad/s)."""
    if log.kind != "twist":
        raise CalibrationError(f"a {log.kind} log: calibrate its wheel multipliers instead")
    t = np.asarray(log.t, dtype=float) + local.time_offset
    v, w = np.asarray(log.right, float), np.asarray(log.left, float)
    dt = np.diff(t)
    if local.speed_applies_to == "next_interval":  # a command holds until the next sample
        v_int, w_int = v[:-1], w[:-1]
    else:  # a measurement is the mean over the interval before its stamp
        v_int, w_int = v[1:], w[1:]
    ok = dt <= local.max_gap  # a gap is not bridged by a guess
    dt_used = np.where(ok, dt, 0.0)
    inside = (t >= truth.t.min()) & (t <= truth.t.max())
    first = int(np.argmax(inside))
    end = int(np.searchsorted(t, t[first] + fit_until_s))
    pairs = _windows(t[first:], end - first, window_s)
    if len(pairs) < 4:
        raise CalibrationError("too few windows in the fitted part; fit over a longer part")
    i, j = np.array(pairs).T + first
    gt = interpolate_pose(truth, t)
    yaw = np.unwrap(gt.theta)
    cw = np.concatenate([[0.0], np.cumsum(w_int * dt_used)])
    ct = np.concatenate([[0.0], np.cumsum(dt_used)])
    (sw, bw), (sw_std, bw_std) = fit_turn(cw, ct, yaw, i, j)
    dth = np.concatenate([[0.0], (sw * w_int + bw) * dt_used])
    cum = np.cumsum(dth)
    theta = yaw[first] + (cum - cum[first]) - 0.5 * dth  # mid-step heading, from the reference
    c, s = np.cos(theta[1:]), np.sin(theta[1:])
    cvx = np.concatenate([[0.0], np.cumsum(v_int * dt_used * c)])
    cvy = np.concatenate([[0.0], np.cumsum(v_int * dt_used * s)])
    cbx = np.concatenate([[0.0], np.cumsum(dt_used * c)])
    cby = np.concatenate([[0.0], np.cumsum(dt_used * s)])
    b = np.column_stack(
        [
            np.concatenate([cvx[j] - cvx[i], cvy[j] - cvy[i]]),
            np.concatenate([cbx[j] - cbx[i], cby[j] - cby[i]]),
        ]
    )
    _check(b, "speeds: drive at different speeds in the fitted part")
    (sv, bv), (sv_std, bv_std) = _lstsq(b, np.concatenate([gt.x[j] - gt.x[i], gt.y[j] - gt.y[i]]))
    return {
        "linear_scale": Estimate(sv, sv_std),
        "linear_bias": Estimate(bv, bv_std),
        "angular_scale": Estimate(sw, sw_std),
        "angular_bias": Estimate(bw, bw_std),
    }


def fit_turn(
    turned: np.ndarray, elapsed: np.ndarray, yaw: np.ndarray, i: np.ndarray, j: np.ndarray
):
    """(scale, bias) and their standard errors with yaw[j] - yaw[i] = scale * (turned[j] -
    turned[i]) + bias * (elapsed[j] - elapsed[i]) over the windows (i, j): a reported turn rate's
    scale and bias (rad/s) from the reference's heading. ``turned`` and ``elapsed`` are
    cumulative (rad, s)."""
    a = np.column_stack([turned[j] - turned[i], elapsed[j] - elapsed[i]])
    _check(a, "turn rates: drive turns of different rates (and stand still) in the fitted part")
    return _lstsq(a, yaw[j] - yaw[i])


def _check(a: np.ndarray, missing: str) -> None:
    scale = np.linalg.norm(a, axis=0)
    if np.any(scale == 0) or np.linalg.cond(a / scale) > MAX_CONDITION:
        raise CalibrationError(f"the motion does not separate scale from bias: {missing}")


def twist_as_wheel_angles(
    log: WheelLog, local: LocalisationParameters, kinematics: KinematicsParameters
) -> WheelLog:
    """A body-twist log as the wheel angles (rad, cumulative) the nominal kinematics turn it
    into, with its scale and bias terms and its time offset applied, each sample held as
    ``speed_applies_to`` says and gaps not bridged: what the wheel noise is measured on."""
    t = np.asarray(log.t, dtype=float) + local.time_offset
    v, w = corrected_twist(np.asarray(log.right, float), np.asarray(log.left, float), local)
    dt = np.diff(t)
    held = slice(None, -1) if local.speed_applies_to == "next_interval" else slice(1, None)
    dt_used = np.where(dt <= local.max_gap, dt, 0.0)
    dr, dl = DiffDriveKinematics(kinematics).wheel_increment(v[held] * dt_used, w[held] * dt_used)
    return WheelLog(
        "angles", t, np.concatenate([[0.0], np.cumsum(dr)]), np.concatenate([[0.0], np.cumsum(dl)])
    )
