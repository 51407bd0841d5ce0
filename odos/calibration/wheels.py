"""Calibrating the wheel odometry from a pose reference (motion capture, any ground truth):
the two-step least squares of Antonelli et al. (2005) and Censi et al. (2013).

1. Heading is linear in J_R = r_R / b and J_L = -r_L / b: over a window, the ground truth's
   heading change is J_R * (sum of dphi_R) + J_L * (sum of dphi_L). Windows are stacked and
   solved; the condition number of the stacked matrix says whether the motion excites both
   wheels differently (a straight-only log cannot separate them: it is refused).
2. One scale from positions: with the heading rebuilt from step 1 (midpoint of each sample),
   the ground truth's displacement over a window is b * sum 0.5 (J_R dphi_R - J_L dphi_L)
   [cos theta, sin theta]; b by linear least squares; r_R = J_R b, r_L = -J_L b.
The two radii are never refitted independently afterwards (that destroys the differential
information: ../shared/reference/calibration.md). Pure: numpy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import OdosError
from ..odometry import KinematicsParameters, tick_increments
from ..trajectory import Trajectory, WheelLog, interpolate_pose

#: The stacked heading matrix (columns scaled to unit norm) must be better conditioned than this.
MAX_CONDITION = 100.0


class CalibrationError(OdosError):
    """The data cannot calibrate (the message says what motion or data is missing)."""


@dataclass(frozen=True)
class Estimate:
    value: float
    std: float  # standard error

    def __post_init__(self) -> None:  # plain floats (numpy scalars print as np.float64(...))
        object.__setattr__(self, "value", float(self.value))
        object.__setattr__(self, "std", float(self.std))


@dataclass(frozen=True)
class WheelCalibration:
    right_wheel_radius_multiplier: Estimate
    left_wheel_radius_multiplier: Estimate
    wheel_separation_multiplier: Estimate
    condition_number: float
    windows: int
    fit_until_s: float  # log time (s since its first sample) of the end of the fitted part

    def kinematics(self, nominal: KinematicsParameters) -> KinematicsParameters:
        import msgspec

        return msgspec.structs.replace(
            nominal,
            right_wheel_radius_multiplier=self.right_wheel_radius_multiplier.value,
            left_wheel_radius_multiplier=self.left_wheel_radius_multiplier.value,
            wheel_separation_multiplier=self.wheel_separation_multiplier.value,
        )


def wheel_increments(log: WheelLog, kin: KinematicsParameters) -> tuple[np.ndarray, ...]:
    """Stamps and per-sample wheel rotations (rad) of a wheel log: (t, dphi_R, dphi_L); the
    first sample is the reference (zero)."""
    t = np.asarray(log.t, dtype=float)
    if log.kind == "ticks":
        per_tick = 2 * math.pi / kin.ticks_per_revolution
        dr = tick_increments(log.right, kin.encoder_counter_bits) * per_tick
        dl = tick_increments(log.left, kin.encoder_counter_bits) * per_tick
    elif log.kind == "angles":
        dr, dl = np.diff(log.right.astype(float)), np.diff(log.left.astype(float))
    elif log.kind == "speeds":  # the mean over the interval that ends at each stamp
        dt = np.diff(t)
        dr, dl = log.right[1:] * dt, log.left[1:] * dt
    else:
        raise CalibrationError(
            f"{log.kind} logs have no wheel readings to calibrate radii "
            f"with; a body-twist log needs scale and bias terms"
        )
    return t, np.concatenate([[0.0], dr]), np.concatenate([[0.0], dl])


def _windows(t: np.ndarray, end: int, window_s: float, stride: int = 5) -> list[tuple[int, int]]:
    """Windows of ``window_s`` starting every ``stride`` samples (overlapping): each reference
    sample's noise enters few equations, so it averages out over the fitted part."""
    starts = np.arange(0, end, stride)
    stops = np.searchsorted(t, t[starts] + window_s)
    keep = stops < end
    return list(zip(starts[keep].tolist(), stops[keep].tolist(), strict=False))


def calibrate_wheels(
    log: WheelLog,
    truth: Trajectory,
    nominal: KinematicsParameters,
    fit_until_s: float,
    window_s: float = 4.0,
) -> WheelCalibration:
    """The multipliers of ``nominal`` that make the wheels explain ``truth`` over the first
    ``fit_until_s`` seconds of the log."""
    t, dr, dl = wheel_increments(log, nominal)
    inside = (t >= truth.t.min()) & (t <= truth.t.max())
    t, dr, dl = t[inside], dr[inside], dl[inside]
    dr[0] = dl[0] = 0.0
    end = int(np.searchsorted(t, t[0] + fit_until_s))
    pairs = _windows(t, end, window_s)
    if len(pairs) < 4:
        raise CalibrationError(
            f"only {len(pairs)} windows of {window_s:g} s in the fitted part; "
            f"fit over a longer part of the log (--fit-until)"
        )
    gt = interpolate_pose(truth, t)
    yaw = np.unwrap(gt.theta)
    cr, cl = np.cumsum(dr), np.cumsum(dl)
    i, j = np.array(pairs).T
    a = np.column_stack([cr[j] - cr[i], cl[j] - cl[i]])
    y = yaw[j] - yaw[i]
    scale = np.linalg.norm(a, axis=0)
    if np.any(scale == 0):
        raise CalibrationError("a wheel never turns in the fitted part")
    cond = float(np.linalg.cond(a / scale))
    if cond > MAX_CONDITION:
        raise CalibrationError(
            f"the motion does not excite the two wheels differently (condition number "
            f"{cond:.0f} > {MAX_CONDITION:g}): drive turns (spins or arcs) as well as straights"
        )
    (jr, jl), (jr_std, jl_std) = _lstsq(a, y)
    # step 2: the heading rebuilt from step 1, at the middle of each sample
    dth = jr * dr + jl * dl
    theta = yaw[0] + np.cumsum(dth) - 0.5 * dth
    ds_over_b = 0.5 * (jr * dr - jl * dl)
    ux, uy = np.cumsum(ds_over_b * np.cos(theta)), np.cumsum(ds_over_b * np.sin(theta))
    bx = np.concatenate([ux[j] - ux[i], uy[j] - uy[i]])[:, None]
    by = np.concatenate([gt.x[j] - gt.x[i], gt.y[j] - gt.y[i]])
    (b,), (b_std,) = _lstsq(bx, by)
    r_nom, b_nom = nominal.wheel_radius, nominal.wheel_separation
    rr, rl = jr * b, -jl * b

    def rel(v, parts):  # first-order standard error of a product of independent factors
        return abs(v) * math.sqrt(sum((s / x) ** 2 for x, s in parts))

    return WheelCalibration(
        right_wheel_radius_multiplier=Estimate(
            rr / r_nom, rel(rr / r_nom, [(jr, jr_std), (b, b_std)])
        ),
        left_wheel_radius_multiplier=Estimate(
            rl / r_nom, rel(rl / r_nom, [(jl, jl_std), (b, b_std)])
        ),
        wheel_separation_multiplier=Estimate(b / b_nom, b_std / b_nom),
        condition_number=cond,
        windows=len(pairs),
        fit_until_s=float(t[end - 1] - t[0]),
    )


def _lstsq(a: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least squares solution and its standard errors (residual variance times (A'A)^-1; with
    overlapping windows the equations' noise is correlated, so these are a lower bound)."""
    x, *_ = np.linalg.lstsq(a, y, rcond=None)
    dof = max(len(y) - a.shape[1], 1)
    sigma2 = float(np.sum((y - a @ x) ** 2)) / dof
    cov = sigma2 * np.linalg.inv(a.T @ a)
    return x, np.sqrt(np.diag(cov))
