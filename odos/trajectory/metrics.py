"""Trajectory error metrics, with evo's definitions (evo itself is GPL and is not used here).

- Association: ground truth is interpolated (linear, heading unwrapped) at the estimate's stamps
  inside the ground truth's time span (evo pairs nearest stamps; at 60-100 Hz the two agree to
  well below the errors measured).
- APE: translation RMSE with no least-squares alignment; the estimate is only placed at the
  ground truth's pose at the first common stamp ("a common start", evo's --align_origin).
- RPE per metre: evo's RPE with delta = 1 m and pairs from the reference
  (``evo_rpe --delta 1 --delta_unit m --pairs_from_reference``; "per metre travelled" means the
  ground truth's metres, where evo's default would count the estimate's): successive pairs
  (i, j), j the first sample after i where the ground truth has travelled delta metres,
  error = |trans((G_i^-1 G_j)^-1 (E_i^-1 E_j))|, RMSE over the pairs, divided by delta.
  tests/test_eval_vs_evo.py checks APE and RPE against evo itself to 1e-9.
- Final error, and as a percentage of the distance the ground truth travelled.
- Error after a horizon (60 s): from the common start; and the mean over windows started every
  10 s, each re-anchored at the ground truth, which does not saturate in a bounded arena.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from ..errors import OdosError
from ..geometry import wrap_angle
from .io import interpolate_pose
from .trajectory import Trajectory


class EvaluationError(OdosError, ValueError):
    """An estimate that cannot be compared with the ground truth (the message says why)."""


@dataclass
class Metrics:
    samples: int
    duration_s: float
    distance_m: float
    ape_rmse_m: float
    ape_max_m: float
    rpe_per_m: float  # m of error per m travelled (RMSE over 1 m segments)
    final_error_m: float
    final_error_percent: float
    error_after_horizon_m: float  # at start + horizon, or NaN if shorter
    windowed_error_after_horizon_m: float
    horizon_s: float
    ape_mean_m: float = math.nan
    ape_median_m: float = math.nan
    ape_std_m: float = math.nan
    ape_heading_rmse_deg: float = math.nan  # |wrap(theta_est - theta_gt)|, RMSE
    rpe_heading_deg_per_m: float = math.nan  # heading part of the RPE, per metre
    #: how stamps were paired (evo pairs nearest stamps within 10 ms; this interpolates)
    association: str = (
        "ground truth interpolated at the estimate's stamps (linear, heading unwrapped)"
    )

    def as_dict(self) -> dict:
        return asdict(self)


def _se2_compose_inv(xa, ya, tha, xb, yb, thb):
    """a^-1 * b for planar poses (arrays)."""
    c, s = np.cos(tha), np.sin(tha)
    dx, dy = xb - xa, yb - ya
    return c * dx + s * dy, -s * dx + c * dy, thb - tha


def align_start(est: Trajectory, gt: Trajectory) -> Trajectory:
    """Move the estimate rigidly so its first pose is the ground truth's at that stamp."""
    g = interpolate_pose(gt, est.t[:1])
    dth = g.theta[0] - est.theta[0]
    c, s = math.cos(dth), math.sin(dth)
    x0, y0 = est.x - est.x[0], est.y - est.y[0]
    return Trajectory(
        est.t, g.x[0] + c * x0 - s * y0, g.y[0] + s * x0 + c * y0, wrap_angle(est.theta + dth)
    )


def rpe_pairs(steps: np.ndarray, delta: float) -> list[tuple[int, int]]:
    """Successive pairs (i, j): j is the first sample where the path since i, summed step by
    step as evo sums it, reaches delta; then i = j. ``steps`` are the lengths between samples."""
    ends = [0]
    path = 0.0
    for k, step in enumerate(steps.tolist(), start=1):
        path += step
        if path >= delta:
            ends.append(k)
            path = 0.0
    return list(zip(ends, ends[1:], strict=False))


def evaluate(
    est: Trajectory,
    gt: Trajectory,
    horizon_s: float = 60.0,
    delta_m: float = 1.0,
    align: bool = True,
) -> tuple[Metrics, Trajectory, Trajectory]:
    """Metrics, the associated estimate and the ground truth at its stamps."""
    inside = (est.t >= gt.t.min()) & (est.t <= gt.t.max())
    if np.count_nonzero(inside) < 2:
        raise EvaluationError("estimate and ground truth share fewer than two stamps in time")
    est = Trajectory(est.t[inside], est.x[inside], est.y[inside], est.theta[inside])
    if align:
        est = align_start(est, gt)
    ref = interpolate_pose(gt, est.t)
    err = np.hypot(est.x - ref.x, est.y - ref.y)
    heading = wrap_angle(est.theta - ref.theta)
    steps = np.hypot(np.diff(ref.x), np.diff(ref.y))
    distance = np.concatenate([[0.0], np.cumsum(steps)])
    pairs = rpe_pairs(steps, delta_m)
    if pairs:
        i, j = np.array(pairs).T
        gx, gy, gth = _se2_compose_inv(
            ref.x[i], ref.y[i], ref.theta[i], ref.x[j], ref.y[j], ref.theta[j]
        )
        ex, ey, eth = _se2_compose_inv(
            est.x[i], est.y[i], est.theta[i], est.x[j], est.y[j], est.theta[j]
        )
        rx, ry, rth = _se2_compose_inv(gx, gy, gth, ex, ey, eth)
        rpe = float(np.sqrt(np.mean(rx * rx + ry * ry))) / delta_m
        rth = wrap_angle(rth)
        rpe_heading = math.degrees(float(np.sqrt(np.mean(rth * rth)))) / delta_m
    else:
        rpe = rpe_heading = math.nan
    t0 = est.t[0]
    at = t0 + horizon_s
    after = math.nan
    if at <= est.t[-1]:
        k = int(np.searchsorted(est.t, at))
        after = float(err[min(k, len(err) - 1)])
    windows = []
    for start in np.arange(t0, est.t[-1] - horizon_s, 10.0):
        a = int(np.searchsorted(est.t, start))
        b = int(np.searchsorted(est.t, start + horizon_s))
        if b >= len(est.t):
            break
        gx, gy, _ = _se2_compose_inv(
            ref.x[a], ref.y[a], ref.theta[a], ref.x[b], ref.y[b], ref.theta[b]
        )
        ex, ey, _ = _se2_compose_inv(
            est.x[a], est.y[a], est.theta[a], est.x[b], est.y[b], est.theta[b]
        )
        windows.append(math.hypot(gx - ex, gy - ey))
    total = float(distance[-1])
    m = Metrics(
        samples=len(est.t),
        duration_s=float(est.t[-1] - est.t[0]),
        distance_m=total,
        ape_rmse_m=float(np.sqrt(np.mean(err * err))),
        ape_max_m=float(err.max()),
        rpe_per_m=rpe,
        final_error_m=float(err[-1]),
        final_error_percent=100.0 * float(err[-1]) / total if total > 0 else math.nan,
        error_after_horizon_m=after,
        windowed_error_after_horizon_m=float(np.mean(windows)) if windows else math.nan,
        horizon_s=horizon_s,
        ape_mean_m=float(np.mean(err)),
        ape_median_m=float(np.median(err)),
        ape_std_m=float(np.std(err)),
        ape_heading_rmse_deg=math.degrees(float(np.sqrt(np.mean(heading * heading)))),
        rpe_heading_deg_per_m=rpe_heading,
    )
    return m, est, ref
