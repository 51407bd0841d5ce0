"""Pose covariance from wheel noise.

Sigma_k = F Sigma_(k-1) F^T + G N G^T over the state (x, y, yaw), with F = d(pose_k)/d(pose_(k-1))
and G = d(pose_k)/d(dphi_right, dphi_left). The noise is on the wheel angle increments:
N = diag(kr |dphi_R|, kl |dphi_L|), kr and kl in rad^2 per rad of wheel rotation, so a path's
covariance does not depend on how finely it is sampled (the noise adds like a random walk in
wheel angle). All cross terms are kept.

F has the form [[1, 0, -dy], [0, 1, dx], [0, 0, 1]]; a product of such matrices is the same form
with the summed displacement. That makes the recursion a sum of polynomials in the positions,
which :func:`batch_covariance` evaluates with cumulative sums (no Python loop).
"""

from __future__ import annotations

import numpy as np

from .kinematics import DiffDriveKinematics


def step_noise(kin: DiffDriveKinematics, jac, dphi_r, dphi_l, kr: float, kl: float):
    """G N G^T of one step (or of arrays of steps), from the step's Jacobian ``jac`` =
    (dx_ds, dx_dtheta, dy_ds, dy_dtheta) (see integration.step_terms). Returns Q's six distinct
    entries (q00, q01, q02, q11, q12, q22)."""
    dx_ds, dx_dth, dy_ds, dy_dth = jac
    j00, j01, j10, j11 = kin.jacobian  # d(ds, dtheta)/d(dphi_r, dphi_l)
    # G = [[dx_ds, dx_dth], [dy_ds, dy_dth], [0, 1]] @ j, columns for right and left wheel.
    g0r = dx_ds * j00 + dx_dth * j10
    g0l = dx_ds * j01 + dx_dth * j11
    g1r = dy_ds * j00 + dy_dth * j10
    g1l = dy_ds * j01 + dy_dth * j11
    g2r, g2l = j10, j11
    nr = kr * abs(dphi_r)
    nl = kl * abs(dphi_l)
    return (
        g0r * g0r * nr + g0l * g0l * nl,
        g0r * g1r * nr + g0l * g1l * nl,
        g0r * g2r * nr + g0l * g2l * nl,
        g1r * g1r * nr + g1l * g1l * nl,
        g1r * g2r * nr + g1l * g2l * nl,
        g2r * g2r * nr + g2l * g2l * nl,
    )


def bridged_gap_variance(kin: DiffDriveKinematics, dphi_r, dphi_l):
    """The position variance (m^2, per axis) a gap bridged from cumulative positions adds: the
    wheels' rotation over it is known, the shape of the path is not (one arc is assumed). The
    endpoint of a path of the length the wheels rolled, L, lies anywhere in a disc of radius L;
    uniform over it, each axis has variance L^2 / 4. L = 0 (standing) adds nothing."""
    rolled, _ = kin.body_increment(abs(dphi_r), abs(dphi_l))
    return rolled * rolled / 4.0


def propagate(cov, dx: float, dy: float, q):
    """One step of Sigma_k = F Sigma F^T + Q, F = [[1, 0, -dy], [0, 1, dx], [0, 0, 1]], on the six
    distinct entries (s00, s01, s02, s11, s12, s22). Closed form: the algebra that
    batch_covariance sums."""
    s00, s01, s02, s11, s12, s22 = cov
    q00, q01, q02, q11, q12, q22 = q
    return (
        s00 - 2 * dy * s02 + dy * dy * s22 + q00,
        s01 + dx * s02 - dy * s12 - dx * dy * s22 + q01,
        s02 - dy * s22 + q02,
        s11 + 2 * dx * s12 + dx * dx * s22 + q11,
        s12 + dx * s22 + q12,
        s22 + q22,
    )


def to_matrix(cov) -> np.ndarray:
    """The six distinct entries as a symmetric 3x3 matrix."""
    s00, s01, s02, s11, s12, s22 = cov
    return np.array([[s00, s01, s02], [s01, s11, s12], [s02, s12, s22]])


def batch_covariance(
    x: np.ndarray,
    y: np.ndarray,
    q,
    cov0: np.ndarray,
    out: np.ndarray | None = None,
    skip: int = 0,
) -> np.ndarray:
    """Sigma after every step, (n, 3, 3), for positions x, y after each step (x[0], y[0] the
    start, where Sigma = cov0) and per-step noise q (six arrays, q[.][0] ignored). ``out``: where
    to write (n, 3, 3); its first ``skip`` rows are left as they are.

    With F_j..k = [[1, 0, -(y_k - y_j)], [0, 1, x_k - x_j], [0, 0, 1]], Sigma_k is the sum over
    j <= k of F Q_j F^T, a polynomial in x_k, y_k whose coefficients are prefix sums over j.
    Grouping the terms that do not depend on k leaves eight prefix sums (a cumulative sum costs
    several times an elementwise product: it is sequential)."""
    n = len(x)
    x = x - x[0]  # positions relative to the start keep the cancellation small
    y = y - y[0]
    q00, q01, q02, q11, q12, q22 = (np.array(v, dtype=float, copy=True) for v in q)
    # the initial covariance is the j = 0 term, located at the start (x = y = 0)
    q00[0], q01[0], q02[0] = cov0[0, 0], cov0[0, 1], cov0[0, 2]
    q11[0], q12[0], q22[0] = cov0[1, 1], cov0[1, 2], cov0[2, 2]
    yq22, xq22 = y * q22, x * q22
    c = np.cumsum
    C02, C12, C22, CyQ22, CxQ22 = c(q02), c(q12), c(q22), c(yq22), c(xq22)
    # the j-only parts of (s00, s11, s01): q00 + 2 y q02 + y^2 q22, q11 - 2 x q12 + x^2 q22,
    # q01 + y q12 - x q02 - x y q22
    P00 = c(q00 + y * (2 * q02 + yq22))
    P11 = c(q11 + x * (xq22 - 2 * q12))
    P01 = c(q01 + y * q12 - x * (q02 + yq22))
    yC22 = y * C22
    xC22 = x * C22
    s02 = C02 - yC22 + CyQ22
    s12 = C12 + xC22 - CxQ22
    # s00 = sum (q00 - 2 (y_k - y_j) q02 + (y_k - y_j)^2 q22)
    s00 = P00 + y * (yC22 - 2 * (C02 + CyQ22))
    s11 = P11 + x * (xC22 + 2 * (C12 - CxQ22))
    # s01 = sum (q01 - (y_k - y_j) q12 + (x_k - x_j) q02 - (x_k - x_j)(y_k - y_j) q22)
    s01 = P01 - y * C12 + x * (C02 - yC22 + CyQ22) + y * CxQ22
    if out is None:
        out = np.empty((n, 3, 3))
    o = out[skip:]
    k = slice(skip, None)
    o[:, 0, 0], o[:, 0, 1], o[:, 0, 2] = s00[k], s01[k], s02[k]
    o[:, 1, 0], o[:, 1, 1], o[:, 1, 2] = s01[k], s11[k], s12[k]
    o[:, 2, 0], o[:, 2, 1], o[:, 2, 2] = s02[k], s12[k], C22[k]
    return out
