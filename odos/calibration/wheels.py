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
from dataclasses import dataclass, field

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
    fit_until_s: float  # seconds fitted, over all runs
    skipped: dict[str, str] = field(default_factory=dict)  # what the data could not fit, why
    clusters: int = 0  # independent clusters of increments behind the standard errors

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


@dataclass(frozen=True)
class FitRun:
    """One run to fit: its wheel log (stamps already on the reference's clock), its reference,
    and how much of it to fit on (s from its first sample inside the reference; inf: all)."""

    log: WheelLog
    truth: Trajectory
    fit_until_s: float = math.inf


@dataclass
class _RunData:
    t: np.ndarray
    dr: np.ndarray
    dl: np.ndarray
    yaw: np.ndarray  # the reference's heading, unwrapped, at t
    pos: np.ndarray  # the reference's position as x + iy, at t
    i: np.ndarray  # windows (start, stop) in the fitted part
    j: np.ndarray
    fitted_s: float
    distance_m: float  # driven in the fitted part, by the reference


def _driven(t: np.ndarray, pos: np.ndarray) -> float:
    """The distance the reference moved, over 1 s steps (its noise, summed sample by sample,
    would pass for metres of driving)."""
    k = np.searchsorted(t, np.arange(t[0], t[-1], 1.0)) if len(t) else np.zeros(0, int)
    return float(np.sum(np.abs(np.diff(pos[k])))) if len(k) > 1 else 0.0


def _prepare(run: FitRun, nominal: KinematicsParameters, window_s: float) -> _RunData:
    t, dr, dl = wheel_increments(run.log, nominal)
    inside = (t >= run.truth.t.min()) & (t <= run.truth.t.max())
    t, dr, dl = t[inside], dr[inside], dl[inside]
    if len(t) < 2:
        raise CalibrationError("the log and its reference do not overlap in time")
    dr[0] = dl[0] = 0.0
    end = int(np.searchsorted(t, t[0] + run.fit_until_s))
    gt = interpolate_pose(run.truth, t)
    pos = gt.x + 1j * gt.y
    pairs = _windows(t, end, window_s)
    i, j = (np.array(c, dtype=int) for c in zip(*pairs, strict=True)) if pairs else ([], [])
    i, j = np.asarray(i, dtype=int), np.asarray(j, dtype=int)
    last = max(end - 1, 0)
    return _RunData(
        t,
        dr,
        dl,
        np.unwrap(gt.theta),
        pos,
        i,
        j,
        float(t[last] - t[0]),
        _driven(t[: last + 1], pos[: last + 1]),
    )


#: The standard errors' clusters: consecutive increments of the residual over this span (s).
#: Checked by the coverage tests (tests/unit/test_calibration_runs.py, bench.calibration).
CLUSTER_S = 1.0
#: The reference's white noise is told from the random walk of the wheels' slip by a moving
#: average over this span (s).
SMOOTH_S = 0.2
#: The position step (the absolute scale) needs the robot to have driven this far (m).
MIN_DISTANCE_M = 0.5


def _heading_rows(runs: list[_RunData]) -> tuple[np.ndarray, np.ndarray]:
    """Each window's (sum dphi_R, sum dphi_L) and the reference's heading change over it."""
    a, y = [], []
    for r in runs:
        cr, cl = np.cumsum(r.dr), np.cumsum(r.dl)
        a.append(np.column_stack([cr[r.j] - cr[r.i], cl[r.j] - cl[r.i]]))
        y.append(r.yaw[r.j] - r.yaw[r.i])
    return np.concatenate(a), np.concatenate(y)


def _position_rows(runs: list[_RunData], jr: float, jl: float):
    """Each window's displacement as the wheels give it, split by wheel: (PR, PL) with the
    displacement b (jr PR - jl PL), and the reference's own (x + iy). The heading inside a
    window is the reference's at its start plus the wheels' turn since (a heading rebuilt over
    the whole run would let a small turn-rate error rotate every later window)."""
    pr, pl, got = [], [], []
    for r in runs:
        dth = jr * r.dr + jl * r.dl
        big = np.cumsum(dth)
        e = np.exp(1j * (big - 0.5 * dth))
        ur, ul = np.cumsum(0.5 * r.dr * e), np.cumsum(0.5 * r.dl * e)
        anchor = np.exp(1j * (r.yaw[r.i] - big[r.i]))
        pr.append(anchor * (ur[r.j] - ur[r.i]))
        pl.append(anchor * (ul[r.j] - ul[r.i]))
        got.append(r.pos[r.j] - r.pos[r.i])
    return np.concatenate(pr), np.concatenate(pl), np.concatenate(got)


def _over_windows(values: np.ndarray, i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """For every increment k (from sample k-1 to k): the sum of ``values`` over the windows that
    hold it (i < k <= j)."""
    acc = np.zeros((n + 1, *values.shape[1:]), dtype=values.dtype)
    np.add.at(acc, i + 1, values)
    np.add.at(acc, j + 1, -values)
    return np.cumsum(acc, axis=0)[:n]


def _smooth(x: np.ndarray, m: int) -> np.ndarray:
    """The centred moving average of x over m samples (fewer at the ends)."""
    c = np.concatenate([np.zeros((1, *x.shape[1:]), dtype=x.dtype), np.cumsum(x, axis=0)])
    k = np.arange(len(x))
    lo, hi = np.maximum(k - m // 2, 0), np.minimum(k + m - m // 2, len(x))
    shape = (-1,) + (1,) * (x.ndim - 1)
    return (c[hi] - c[lo]) / (hi - lo).reshape(shape)


def _split_score(cum: np.ndarray, weight: np.ndarray, m: int) -> np.ndarray:
    """Per-increment terms whose sum is sum_k dcum_k weight_k (the score of windows whose
    residual is the difference of ``cum`` at their ends; weight_k: the sum of the windows'
    weights that hold increment k), split so that white noise in ``cum`` (the reference's)
    stays inside one cluster: the smooth part of cum enters by its increments (a random walk's
    are independent), the rest by its samples against the weight's change (by parts), so no
    sample's noise is shared by two clusters' terms with opposite signs."""
    smooth = _smooth(cum, m)
    rough = cum - smooth
    d_smooth = np.concatenate([smooth[:1], np.diff(smooth, axis=0)])
    d_weight = weight - np.concatenate([weight[1:], np.zeros_like(weight[:1])])
    if weight.ndim > cum.ndim:
        d_smooth, rough = d_smooth[:, None], rough[:, None]
    return d_smooth * weight + rough * d_weight


def _sandwich(runs: list[_RunData], jr: float, jl: float, b: float, fit_heading, fit_scale):
    """The covariance of (jr, jl, b) as a stacked M-estimator's sandwich H^-1 V H^-T, V summed
    over clusters of CLUSTER_S of consecutive increments. Each window's residual is the sum of
    the residual's increments inside it, so the score is a sum over increments, each weighted
    by every window that holds it: overlapping windows are counted as what they are (the same
    increments, many times), and the increments' variance may change along the run (a wheel's
    noise grows with its rotation). Increments in different clusters are nearly independent
    (wheel slip is white, the reference's noise and the tick quantisation reach one
    neighbour)."""
    scores, clusters, hess = [], [], np.zeros((3, 3))
    first_cluster = 0
    for r in runs:
        n = len(r.t)
        dth = jr * r.dr + jl * r.dl
        big = np.cumsum(dth)
        q = 0.5 * (jr * r.dr - jl * r.dl) * np.exp(1j * (big - 0.5 * dth))
        qr = 0.5 * r.dr * np.exp(1j * (big - 0.5 * dth))
        ql = 0.5 * r.dl * np.exp(1j * (big - 0.5 * dth))
        cq, cqr, cql = np.cumsum(q), np.cumsum(qr), np.cumsum(ql)
        anchor = np.exp(1j * (r.yaw[r.i] - big[r.i]))
        pred, pr, pl = (anchor * (c[r.j] - c[r.i]) for c in (cq, cqr, cql))
        cr, cl = np.cumsum(r.dr), np.cumsum(r.dl)
        a = np.column_stack([cr[r.j] - cr[r.i], cl[r.j] - cl[r.i]])
        # the heading residual, cumulative: yaw - yaw_0 - the wheels' turn
        res = (r.yaw - r.yaw[0]) - big
        g = _over_windows(a, r.i, r.j, n)
        big_g = _over_windows(np.conj(pred), r.i, r.j, n)
        m = max(int(round(SMOOTH_S / max(float(np.median(np.diff(r.t))), 1e-9))), 1)
        s12 = _split_score(res, g, m)
        # The position residual of a window, to first order: the wheels' path on the reference's
        # (smoothed) heading against the reference's positions (one cumulative process), plus
        # the heading residual's increments inside the window, each turning the rest of it:
        # increment k moves window w's end by i (V_j - V_k-1) b, V the path's cumulative sum.
        heading = _smooth(r.yaw, m)
        mid = np.concatenate([heading[:1], 0.5 * (heading[1:] + heading[:-1])])
        v = 0.5 * (jr * r.dr - jl * r.dl) * np.exp(1j * mid)
        cv = np.cumsum(v)
        before = np.concatenate([[0.0], cv[:-1]])
        turn = (
            1j * b * (_over_windows(np.conj(pred) * cv[r.j], r.i, r.j, n) - big_g * before)
        ).real
        s3 = _split_score((r.pos - r.pos[0]) - b * cv, big_g, m).real + _split_score(res, turn, m)
        scores.append(np.column_stack([s12, s3]))
        c = first_cluster + ((r.t - r.t[0]) // CLUSTER_S).astype(int)
        clusters.append(c)
        first_cluster = int(c.max()) + 1
        hess[:2, :2] -= a.T @ a
        # the position equations depend on (jr, jl) through the arc lengths and, as the heading
        # residual does, through the heading inside each window (the same turn weights)
        hess[2, 0] -= b * float(np.sum((np.conj(pred) * pr).real)) + float(turn @ r.dr)
        hess[2, 1] += b * float(np.sum((np.conj(pred) * pl).real)) - float(turn @ r.dl)
        hess[2, 2] -= float(np.sum(np.abs(pred) ** 2))
    scores, clusters = np.concatenate(scores), np.concatenate(clusters)
    keep = [k for k, on in enumerate((fit_heading, fit_heading, fit_scale)) if on]
    unique, index = np.unique(clusters, return_inverse=True)
    per_cluster = np.zeros((len(unique), 3))
    np.add.at(per_cluster, index, scores)
    per_cluster = per_cluster[:, keep]
    g_count = len(unique)
    # the clusters as independent (the smoothing split keeps the reference's noise inside one;
    # Bartlett cross terms to neighbours only shrank the errors below the coverage test's)
    v = per_cluster.T @ per_cluster
    v *= g_count / max(g_count - 1, 1)
    h_inv = np.linalg.inv(hess[np.ix_(keep, keep)])
    cov = np.zeros((3, 3))
    cov[np.ix_(keep, keep)] = h_inv @ v @ h_inv.T
    return cov, g_count


def _scale(pr, pl, got, jr: float, jl: float) -> float:
    """b: the least squares of the reference's displacements on the wheels' (per unit b)."""
    pred = jr * pr - jl * pl
    return float(np.sum((np.conj(pred) * got).real) / np.sum(np.abs(pred) ** 2))


def calibrate_wheel_runs(
    runs: list[FitRun], nominal: KinematicsParameters, window_s: float = 4.0
) -> WheelCalibration:
    """One set of multipliers of ``nominal`` that makes the wheels of every run explain its
    reference over the run's fitted part (each run on its own start and heading). What the data
    cannot support is skipped and said so in ``skipped``, never guessed: the heading step
    (``separation``: r_R/b and r_L/b) needs windows and turns; the position step (``scale``: b)
    needs driving. Without turns one common scale is fitted on the nominal ratios; without
    driving the radii stay relative to the nominal separation. Standard errors: a sandwich over
    clusters of the residual's increments (:func:`_sandwich`), honest for overlapping windows."""
    data = [_prepare(run, nominal, window_s) for run in runs]
    windows = sum(len(d.i) for d in data)
    fitted_s = sum(d.fitted_s for d in data)
    distance = sum(d.distance_m for d in data)
    skipped: dict[str, str] = {}
    r_nom, b_nom = nominal.wheel_radius, nominal.wheel_separation
    b0 = b_nom * nominal.wheel_separation_multiplier
    jr0 = r_nom * nominal.right_wheel_radius_multiplier / b0
    jl0 = -r_nom * nominal.left_wheel_radius_multiplier / b0
    cond = math.inf
    if windows < 4 or fitted_s < 2 * window_s:
        skipped["separation"] = skipped["scale"] = (
            f"the fitted part ({fitted_s:.1f} s) holds {windows} windows of {window_s:g} s; the "
            f"heading and position fits need at least {2 * window_s:g} s (or a shorter --window)"
        )
        raise CalibrationError(skipped["separation"])
    a, y = _heading_rows(data)
    scale = np.linalg.norm(a, axis=0)
    cond = float(np.linalg.cond(a / scale)) if np.all(scale > 0) else math.inf
    if cond > MAX_CONDITION:
        skipped["separation"] = (
            "the two wheels turn in one fixed proportion throughout (condition number "
            + (f"{cond:.0f}" if math.isfinite(cond) else "inf")
            + f" > {MAX_CONDITION:g}): drive turns (spins or arcs) as well as straights"
        )
    if distance < MIN_DISTANCE_M:
        skipped["scale"] = (
            f"the robot drove {distance:.2f} m in the fitted part; the scale needs at least "
            f"{MIN_DISTANCE_M:g} m of driving (spins alone give only the radii over the "
            f"separation)"
        )
    if "separation" in skipped and "scale" in skipped:
        raise CalibrationError(skipped["separation"])
    fit_heading, fit_scale = "separation" not in skipped, "scale" not in skipped
    jr, jl = np.linalg.lstsq(a, y, rcond=None)[0] if fit_heading else (jr0, jl0)
    pr, pl, got = _position_rows(data, jr, jl)
    b = _scale(pr, pl, got, jr, jl) if fit_scale else b0
    value = np.array([jr * b / r_nom, -jl * b / r_nom, b / b_nom])
    cov, clusters = _sandwich(data, jr, jl, b, fit_heading, fit_scale)
    if fit_heading:  # the multipliers' gradient in (jr, jl, b)
        grad = np.array(
            [[b / r_nom, 0.0, jr / r_nom], [0.0, -b / r_nom, -jl / r_nom], [0.0, 0.0, 1 / b_nom]]
        )
    else:  # one common factor b / b0 on the nominal multipliers
        grad = np.outer(value / b, [0.0, 0.0, 1.0])
    std = np.sqrt(np.maximum(np.diag(grad @ cov @ grad.T), 0.0))
    return WheelCalibration(
        right_wheel_radius_multiplier=Estimate(value[0], std[0]),
        left_wheel_radius_multiplier=Estimate(value[1], std[1]),
        wheel_separation_multiplier=Estimate(value[2], std[2]),
        condition_number=cond,
        windows=windows,
        fit_until_s=fitted_s,
        skipped=skipped,
        clusters=clusters,
    )


def calibrate_wheels(
    log: WheelLog,
    truth: Trajectory,
    nominal: KinematicsParameters,
    fit_until_s: float,
    window_s: float = 4.0,
) -> WheelCalibration:
    """The multipliers of ``nominal`` that make the wheels explain ``truth`` over the first
    ``fit_until_s`` seconds of the log (one run; refused when the heading step cannot be
    fitted: :func:`calibrate_wheel_runs` fits what it can instead)."""
    cal = calibrate_wheel_runs([FitRun(log, truth, fit_until_s)], nominal, window_s)
    if "separation" in cal.skipped:
        raise CalibrationError(cal.skipped["separation"])
    return cal


def _lstsq(a: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least squares solution and its standard errors (residual variance times (A'A)^-1; with
    overlapping windows the equations' noise is correlated, so these are a lower bound: the wheel
    multipliers' errors come from a sandwich over clusters instead)."""
    x, *_ = np.linalg.lstsq(a, y, rcond=None)
    dof = max(len(y) - a.shape[1], 1)
    sigma2 = float(np.sum((y - a @ x) ** 2)) / dof
    cov = sigma2 * np.linalg.inv(a.T @ a)
    return x, np.sqrt(np.diag(cov))
