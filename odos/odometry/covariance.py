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


def batch_covariance(x: np.ndarray, y: np.ndarray, q, cov0: np.ndarray) -> np.ndarray:
    """Sigma after every step, (n, 3, 3), for positions x, y after each step (x[0], y[0] the
    start, where Sigma = cov0) and per-step noise q (six arrays, q[.][0] ignored)."""
    x = x - x[0]  # positions relative to the start keep the cancellation small
    y = y - y[0]
    q = [np.array(v, dtype=float, copy=True) for v in q]
    q00, q01, q02, q11, q12, q22 = q
    # the initial covariance is the j = 0 term, located at the start
    q00[0], q01[0], q02[0] = cov0[0, 0], cov0[0, 1], cov0[0, 2]
    q11[0], q12[0], q22[0] = cov0[1, 1], cov0[1, 2], cov0[2, 2]
    c = np.cumsum
    C00, C01, C02, C11, C12, C22 = c(q00), c(q01), c(q02), c(q11), c(q12), c(q22)
    CyQ02, CxQ02, CyQ12, CxQ12 = c(y * q02), c(x * q02), c(y * q12), c(x * q12)
    CyQ22, CxQ22 = c(y * q22), c(x * q22)
    Cy2, Cx2, Cxy = c(y * y * q22), c(x * x * q22), c(x * y * q22)
    out = np.empty((len(x), 3, 3))
    s00 = C00 - 2 * y * C02 + 2 * CyQ02 + y * y * C22 - 2 * y * CyQ22 + Cy2
    s01 = C01 - y * C12 + CyQ12 + x * C02 - CxQ02 - (x * y * C22 - x * CyQ22 - y * CxQ22 + Cxy)
    s02 = C02 - y * C22 + CyQ22
    s11 = C11 + 2 * x * C12 - 2 * CxQ12 + x * x * C22 - 2 * x * CxQ22 + Cx2
    s12 = C12 + x * C22 - CxQ22
    out[:, 0, 0], out[:, 0, 1], out[:, 0, 2] = s00, s01, s02
    out[:, 1, 0], out[:, 1, 1], out[:, 1, 2] = s01, s11, s12
    out[:, 2, 0], out[:, 2, 1], out[:, 2, 2] = s02, s12, C22
    return out
