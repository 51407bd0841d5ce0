"""Wheel noise (kr, kl) from the residuals against a pose reference.

The covariance model (odometry/covariance.py) puts independent noise on each wheel's rotation,
variance k |dphi| (rad^2 per rad turned), so over a window the error of a wheel's summed rotation
has variance k * sum |dphi|. With a pose reference the true rotation of each wheel over a window
follows from the reference's own motion through the calibrated kinematics:

    phi_R = (ds + b/2 dtheta) / r_R,   phi_L = (ds - b/2 dtheta) / r_L,

ds the signed arc length (the reference's displacement projected on its heading), dtheta its
heading change. Each wheel's residual is observed on its own, so kr and kl separate even when
both wheels turn alike (a heading residual alone sees only a weighted sum of the two).

What the multipliers left (a leftover radius error grows the residual with the wheel's rotation,
a separation error with the heading change) is fitted and taken out first. Each window's end is the
mean over ``edge_s`` (the reference's 1 mm is 0.02 rad of a 5 cm wheel: averaged down), and the
exposure A of a window is the sum of |dphi| weighted as that averaging weights it. The squared
residual of a window is then k * A + c in expectation, c the reference's and the tick
quantisation's share. Short windows of a few lengths give A a spread, so c and k separate; within
one length the windows do not overlap (independent equations). The fit is weighted by the
variance of a squared Gaussian (2 (k A + c)^2), iterated: the Gaussian maximum-likelihood fit of a
variance line. Short windows carry most of the information (every window carries about the same)
and least of any unmodelled drift. On simulated runs of 600 s the estimates fall within 10 % of
the truth (one in fourteen 25 %); the standard errors (about 7 %) treat the stacked lengths as
independent, so they are a lower bound. Pure: numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..odometry import KinematicsParameters
from ..trajectory import Trajectory, WheelLog, interpolate_pose
from .wheels import CalibrationError, Estimate, wheel_increments

#: Window lengths (s) stacked in the fit: their spread in A is what separates k from c.
WINDOWS_S = (0.3, 0.6, 1.2)


@dataclass(frozen=True)
class WheelNoise:
    kr: Estimate  # rad^2 per rad of right wheel rotation
    kl: Estimate
    reference_variance: Estimate  # c: the reference's (and quantisation's) share, rad^2
    windows: int


def estimate_wheel_noise(
    log: WheelLog,
    truth: Trajectory,
    kinematics: KinematicsParameters,
    fit_until_s: float,
    windows_s=WINDOWS_S,
    edge_s: float = 0.1,
) -> WheelNoise:
    """kr and kl of ``log`` against ``truth`` over its first ``fit_until_s`` seconds, with the
    (already calibrated) ``kinematics``: systematic errors not calibrated out would be counted
    as noise."""
    t, dr, dl = wheel_increments(log, kinematics)
    inside = (t >= truth.t.min()) & (t <= truth.t.max())
    t, dr, dl = t[inside], dr[inside], dl[inside]
    dr[0] = dl[0] = 0.0
    end = int(np.searchsorted(t, t[0] + fit_until_s))
    t, dr, dl = t[:end], dr[:end], dl[:end]
    gt = interpolate_pose(truth, t)
    yaw = np.unwrap(gt.theta)
    mid = yaw[:-1] + 0.5 * np.diff(yaw)
    ds = np.concatenate([[0.0], np.diff(gt.x) * np.cos(mid) + np.diff(gt.y) * np.sin(mid)])
    r_r = kinematics.wheel_radius * kinematics.right_wheel_radius_multiplier
    r_l = kinematics.wheel_radius * kinematics.left_wheel_radius_multiplier
    half_b = 0.5 * kinematics.wheel_separation * kinematics.wheel_separation_multiplier
    # each wheel's cumulative residual; a window's residual is the difference of its ends
    res_r = np.cumsum(dr) - (np.cumsum(ds) + half_b * (yaw - yaw[0])) / r_r
    res_l = np.cumsum(dl) - (np.cumsum(ds) - half_b * (yaw - yaw[0])) / r_l
    # The reference's noise at a window's ends (1 mm is 0.02 rad of a 5 cm wheel) is averaged
    # down over the ``span`` samples that start at each end; the wheels' own random walk is
    # averaged too, which exposure() accounts for exactly.
    span = max(int(np.searchsorted(t, t[0] + edge_s)), 1)
    res_r = _without_systematic(res_r, np.cumsum(dr), yaw, t, span)
    res_l = _without_systematic(res_l, np.cumsum(dl), yaw, t, span)
    rows_r, rows_l = [], []
    for length in windows_s:
        lo = np.searchsorted(t, np.arange(t[0], t[-1], length))
        lo = lo[lo + span <= len(t)]
        i, j = lo[:-1], lo[1:]
        keep = j >= i + span  # the two averaging spans do not overlap
        i, j = i[keep], j[keep]
        for res, d, rows in ((res_r, dr, rows_r), (res_l, dl, rows_l)):
            mean = _span_mean(res, span)
            rows.append(
                np.column_stack([_exposure(np.abs(d), span, i, j), (mean[j] - mean[i]) ** 2])
            )
    rows_r, rows_l = np.concatenate(rows_r), np.concatenate(rows_l)
    if len(rows_r) < 8:
        raise CalibrationError(
            f"only {len(rows_r)} noise windows in the fitted part; fit over "
            f"a longer part of the log (--fit-until)"
        )
    (kr, cr_), (kr_std, cr_std) = _variance_line(rows_r[:, 0], rows_r[:, 1])
    (kl, cl_), (kl_std, cl_std) = _variance_line(rows_l[:, 0], rows_l[:, 1])
    c = 0.5 * (cr_ + cl_)
    return WheelNoise(
        Estimate(kr, kr_std),
        Estimate(kl, kl_std),
        Estimate(c, 0.5 * float(np.hypot(cr_std, cl_std))),
        len(rows_r),
    )


def _variance_line(a: np.ndarray, e2: np.ndarray, iterations: int = 10):
    """(k, c) with E[e2] = k a + c, k and c >= 0, by iteratively reweighted least squares
    (weights 1 / (k a + c)^2: a squared Gaussian's variance is 2 sigma^4), and their standard
    errors from the final weights."""
    if np.ptp(a) <= 0 or not np.any(a > 0):
        raise CalibrationError("the wheels do not turn in the fitted part: no noise to measure")
    design = np.column_stack([a, np.ones_like(a)])
    k, c = np.linalg.lstsq(design, e2, rcond=None)[0]
    floor = 1e-12 + 1e-6 * float(np.mean(e2))
    for _ in range(iterations):
        k, c = max(k, 0.0), max(c, 0.0)
        w = 1.0 / np.maximum(k * a + c, floor) ** 2
        k, c = np.linalg.solve(design.T @ (design * w[:, None]), design.T @ (w * e2))
    k, c = max(float(k), 0.0), max(float(c), 0.0)
    w = 1.0 / np.maximum(k * a + c, floor) ** 2
    cov = 2.0 * np.linalg.inv(design.T @ (design * w[:, None]))  # Var(e2) = 2 (k a + c)^2
    return (k, c), tuple(float(s) for s in np.sqrt(np.diag(cov)))


def _without_systematic(
    residual: np.ndarray, turned: np.ndarray, yaw: np.ndarray, t: np.ndarray, span: int
) -> np.ndarray:
    """The cumulative residual less what the multipliers left: a radius error grows it in
    proportion to the wheel's rotation, a separation error to the heading change. Found by least
    squares on independent one-second increments and taken out, because on long windows its square
    would otherwise pass for noise (a 0.3 % leftover does, on 300 s of driving)."""
    lo = np.searchsorted(t, np.arange(t[0], t[-1], 1.0))
    lo = lo[lo + span <= len(t)]
    means = [_span_mean(x, span)[lo] for x in (residual, turned, yaw)]
    d_res, d_turned, d_yaw = (np.diff(m) for m in means)
    design = np.column_stack([d_turned, d_yaw])
    if len(d_res) < 4 or np.linalg.matrix_rank(design) < 2:
        return residual
    coef = np.linalg.lstsq(design, d_res, rcond=None)[0]
    return residual - coef[0] * turned - coef[1] * yaw


def _span_mean(x: np.ndarray, span: int) -> np.ndarray:
    """mean(x[k:k + span]) for every k with a full span (the tail is padded with the last)."""
    c = np.concatenate([[0.0], np.cumsum(x)])
    k = np.arange(len(x))
    hi = np.minimum(k + span, len(x))
    return (c[hi] - c[k]) / np.maximum(hi - k, 1)


def _exposure(abs_d: np.ndarray, span: int, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """sum of |dphi_k| w_k^2 over the window, w_k the weight of increment k in the difference of
    the span means at j and i: 0 -> 1 over the first span, 1 until j, 1 -> 0 over the last. The
    variance of the averaged residual is k times this (for span 1: the plain sum |dphi|)."""
    c = np.concatenate([[0.0], np.cumsum(abs_d)])
    if span == 1:
        return c[j + 1] - c[i + 1]
    q = np.arange(1, span)
    rise, fall = (q / span) ** 2, ((span - q) / span) ** 2
    padded = np.concatenate([abs_d, np.zeros(span)])
    ramp = np.lib.stride_tricks.sliding_window_view(padded[1:], span - 1)
    up, down = ramp @ rise, ramp @ fall  # [lo] = sum over lo+1 .. lo+span-1
    return up[i] + (c[j + 1] - c[i + span]) + down[j]
