"""Calibrating a body-twist log (t, v, w): scale and bias of v and of w, from windowed
integrals against a pose reference. Regressing increments integrated over windows (heading
change; distance along the mid-step heading), not rates: rate-domain least squares is biased
low by the robot's dynamics (calibration.md: 0.953 found for a true 0.96, 0.9595 so)."""

from __future__ import annotations

import msgspec
import numpy as np

from ..odometry import (
    DiffDriveKinematics,
    KinematicsParameters,
    LocalisationParameters,
    corrected_twist,
)
from ..trajectory import Trajectory, WheelLog, interpolate_pose
from .wheels import MAX_CONDITION, CalibrationError, Estimate, FitRun, _lstsq, _windows


def calibrate_twist(
    log: WheelLog,
    truth: Trajectory,
    local: LocalisationParameters,
    fit_until_s: float,
    window_s: float = 4.0,
) -> dict[str, Estimate]:
    """``linear_scale``, ``linear_bias`` (m/s), ``angular_scale``, ``angular_bias`` (rad/s) of
    one log over its first ``fit_until_s`` seconds (refused if either part cannot be fitted)."""
    shifted = WheelLog(log.kind, log.t + local.time_offset, log.right, log.left)
    fit, skipped = calibrate_twist_runs(
        [FitRun(shifted, truth, fit_until_s)],
        msgspec.structs.replace(local, time_offset=0.0),
        window_s,
    )
    if skipped:
        raise CalibrationError(next(iter(skipped.values())))
    return fit


class _TwistRun:
    def __init__(self, run: FitRun, local: LocalisationParameters, window_s: float):
        log, truth = run.log, run.truth
        if log.kind != "twist":
            raise CalibrationError(f"a {log.kind} log: calibrate its wheel multipliers instead")
        t = np.asarray(log.t, dtype=float)
        v, w = np.asarray(log.right, float), np.asarray(log.left, float)
        dt = np.diff(t)
        if local.speed_applies_to == "next_interval":  # a command holds until the next sample
            self.v, self.w = v[:-1], w[:-1]
        else:  # a measurement is the mean over the interval before its stamp
            self.v, self.w = v[1:], w[1:]
        # a gap is not bridged by a guess, a stamp out of order not integrated backwards
        self.dt = np.where((dt > 0) & (dt <= local.max_gap), dt, 0.0)
        inside = (t >= truth.t.min()) & (t <= truth.t.max())
        if not np.any(inside):
            raise CalibrationError("the log and its reference do not overlap in time")
        first = int(np.argmax(inside))
        end = int(np.searchsorted(t, t[first] + run.fit_until_s))
        pairs = _windows(t[first:], end - first, window_s)
        self.i, self.j = (
            (np.array(pairs, dtype=int).T + first) if pairs else (np.zeros(0, int),) * 2
        )
        gt = interpolate_pose(truth, t)
        self.yaw, self.pos = np.unwrap(gt.theta), gt.x + 1j * gt.y
        self.fitted_s = float(t[max(end - 1, first)] - t[first])

    def turn_rows(self):
        cw = np.concatenate([[0.0], np.cumsum(self.w * self.dt)])
        ct = np.concatenate([[0.0], np.cumsum(self.dt)])
        i, j = self.i, self.j
        return np.column_stack([cw[j] - cw[i], ct[j] - ct[i]]), self.yaw[j] - self.yaw[i]

    def position_rows(self, sw: float, bw: float, rebuilt: bool = True):
        """Each window's displacement per unit of linear scale and of linear bias, and the
        reference's own, complex: the heading either rebuilt from the fitted w from the run's
        first fitted sample on (as replay integrates it; the reference's heading noise stays out
        of the windows) or the reference's own at each mid-step."""
        first = int(self.i[0]) if len(self.i) else 0
        if rebuilt:
            dth = np.concatenate([[0.0], (sw * self.w + bw) * self.dt])
            big = np.cumsum(dth)
            e = np.exp(1j * (self.yaw[first] + big - big[first] - 0.5 * dth))[1:]
        else:
            e = np.exp(1j * (self.yaw[:-1] + 0.5 * np.diff(self.yaw)))
        cv = np.concatenate([[0.0], np.cumsum(self.v * self.dt * e)])
        cb = np.concatenate([[0.0], np.cumsum(self.dt * e)])
        i, j = self.i, self.j
        return cv[j] - cv[i], cb[j] - cb[i], self.pos[j] - self.pos[i]


def calibrate_twist_runs(
    runs: list[FitRun], local: LocalisationParameters, window_s: float = 4.0
) -> tuple[dict[str, Estimate], dict[str, str]]:
    """Scale and bias of w (from the heading) and of v (from the positions) over every fitted
    run (stamps already on the reference's clock; ``local.time_offset`` is not applied again),
    and what was skipped, with why. Standard errors: least squares' own, widened by the
    square root of the windows per independent window (they overlap)."""
    data = [_TwistRun(r, local, window_s) for r in runs]
    n = sum(len(d.i) for d in data)
    fitted_s = sum(d.fitted_s for d in data)
    skipped: dict[str, str] = {}
    out: dict[str, Estimate] = {}
    if n < 4 or fitted_s < 2 * window_s:
        reason = (
            f"the fitted part ({fitted_s:.1f} s) holds {n} windows of {window_s:g} s; scale and "
            f"bias need at least {2 * window_s:g} s of driving"
        )
        return out, {"angular": reason, "linear": reason}
    widen = np.sqrt(n / max(fitted_s / window_s, 1.0))
    rows = [d.turn_rows() for d in data]
    a, y = np.concatenate([r[0] for r in rows]), np.concatenate([r[1] for r in rows])
    sw, bw = local.angular_scale, local.angular_bias
    try:
        _check(a, "turn rates: drive turns of different rates (and stand still) in the fitted part")
        (sw, bw), (sw_std, bw_std) = _lstsq(a, y)
        out["angular_scale"] = Estimate(sw, sw_std * widen)
        out["angular_bias"] = Estimate(bw, bw_std * widen)
    except CalibrationError as exc:
        skipped["angular"] = str(exc)
    # Two headings to project the distance on: the one rebuilt from the fitted w (as replay
    # integrates it), and the reference's own; the fit whose windows it explains better is kept
    # (the first where the reference's heading is noisy, as on MRCLAM; the second where the w
    # fit leaves a drift)
    best = None
    for rebuilt in (True, False):
        rows = [d.position_rows(sw, bw, rebuilt) for d in data]
        pv, pb, got = (np.concatenate([r[k] for r in rows]) for k in range(3))
        b = np.column_stack(
            [np.concatenate([pv.real, pv.imag]), np.concatenate([pb.real, pb.imag])]
        )
        y = np.concatenate([got.real, got.imag])
        try:
            _check(b, "speeds: drive at different speeds in the fitted part")
        except CalibrationError as exc:
            skipped["linear"] = str(exc)
            break
        (sv, bv), (sv_std, bv_std) = _lstsq(b, y)
        rms = float(np.sqrt(np.mean((y - b @ [sv, bv]) ** 2)))
        if best is None or rms < best[0]:
            best = (rms, Estimate(sv, sv_std * widen), Estimate(bv, bv_std * widen))
    if best is not None and "linear" not in skipped:
        out["linear_scale"], out["linear_bias"] = best[1], best[2]
    return out, skipped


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
