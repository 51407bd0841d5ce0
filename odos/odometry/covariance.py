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


def body_noise(kin: DiffDriveKinematics, dphi_r, dphi_l, kr: float, kl: float, out=None):
    """The covariance of each step's (ds, dtheta), j N j^T with N = diag(kr |dphi_r|,
    kl |dphi_l|): its three entries (var ds, cov(ds, dtheta), var dtheta), for arrays of steps
    (``out``: three arrays to write them into, then two as scratch)."""
    n = len(dphi_r)
    a, b, c, nr, nl = np.empty((5, n)) if out is None else out
    j00, j01, j10, j11 = kin.jacobian
    np.abs(dphi_r, out=nr)
    np.abs(dphi_l, out=nl)
    np.multiply(nr, kr * j00 * j00, out=a)
    np.multiply(nr, kr * j00 * j10, out=b)
    np.multiply(nr, kr * j10 * j10, out=c)
    a += np.multiply(nl, kl * j01 * j01, out=nr)
    b += np.multiply(nl, kl * j01 * j11, out=nr)
    nl *= kl * j11 * j11
    c += nl
    return a, b, c


#: rows of the complex and of the real scratch :func:`batch_covariance` takes
COVARIANCE_COMPLEX_ROWS = 3
COVARIANCE_REAL_ROWS = 6


def batch_covariance(
    x: np.ndarray,
    y: np.ndarray,
    jac,
    noise,
    cov0: np.ndarray,
    out: np.ndarray | None = None,
    skip: int = 0,
    work: tuple[np.ndarray, np.ndarray] | None = None,
    extra=None,
) -> np.ndarray:
    """Sigma after every step, (n, 3, 3), for positions x, y after each step (x[0], y[0] the
    start, where Sigma = cov0), the steps' Jacobians ``jac`` = (dx_ds, dx_dtheta, dy_ds,
    dy_dtheta) and noise = body_noise(...) (n - 1 steps each: step j leads from row j to row
    j + 1). ``extra``: (step indices, variance) added to both position variances (bridged gaps).
    ``out``: where to write (n, 3, 3); its first ``skip`` rows are left as they are. ``work``:
    (complex COVARIANCE_COMPLEX_ROWS x n, real COVARIANCE_REAL_ROWS x n) scratch.

    Step j's noise reaches row k as N S N^T, with S the (ds, dtheta) covariance and
    N = F_j..k M_j = [[dx_ds, ex - y_k], [dy_ds, ey + x_k], [0, 1]], where F_j..k =
    [[1, 0, -(y_k - y_j)], [0, 1, x_k - x_j], [0, 0, 1]] is the product of the pose Jacobians
    after it, M_j the step's Jacobian, ex = dx_dtheta + y_j and ey = dy_dtheta - x_j (the
    position after step j). So
    Sigma_k is a polynomial in x_k, y_k with six prefix sums over j as coefficients; the initial
    covariance is their j = 0 term. A cumulative sum is sequential (about 4 ns an element here
    against 0.5 for a product); a complex one runs two in one pass at the cost of one, so the six
    are three passes, and Q = G N G^T itself is never formed."""
    n = len(x)
    if work is None:
        work = np.empty((COVARIANCE_COMPLEX_ROWS, n), complex), np.empty((COVARIANCE_REAL_ROWS, n))
    z, r = work[0][:, :n], work[1][:, :n]
    uv, pp, pc = z  # (U, V), (P00, P11), (P01, C): the six prefix sums
    xr, yr, ex, ey, t1, t2 = r
    np.subtract(x, x[0], out=xr)  # positions relative to the start keep the cancellation small
    np.subtract(y, y[0], out=yr)
    dx_ds, dx_dth, dy_ds, dy_dth = jac
    sa, sb, sc = noise
    m = n - 1
    ex, ey, ax, ay = ex[:m], ey[:m], t1[:m], t2[:m]
    np.add(dx_dth, yr[1:], out=ex)
    np.subtract(dy_dth, xr[1:], out=ey)
    # S g for g = (dx_ds, ex) and (dy_ds, ey): (ax, U term) and (ay, V term)
    u_term = np.multiply(sb, dx_ds, out=uv.real[1:])
    u_term += np.multiply(sc, ex, out=ax)
    v_term = np.multiply(sb, dy_ds, out=uv.imag[1:])
    v_term += np.multiply(sc, ey, out=ay)
    tmp = pc.real[1:]  # scratch until P01 goes there
    np.multiply(sa, dx_ds, out=ax)
    ax += np.multiply(sb, ex, out=tmp)
    np.multiply(sa, dy_ds, out=ay)
    ay += np.multiply(sb, ey, out=tmp)
    # g S g^T: P00 = (dx_ds, ex).(ax, U), P11 = (dy_ds, ey).(ay, V), P01 = (dx_ds, ex).(ay, V)
    for into, g_s, s_g, g_e, s_e in (
        (pp.real[1:], dx_ds, ax, ex, u_term),
        (pp.imag[1:], dy_ds, ay, ey, v_term),
        (pc.real[1:], dx_ds, ay, ex, v_term),
    ):
        np.multiply(g_s, s_g, out=into)
        np.add(into, np.multiply(g_e, s_e, out=ax), out=into)
    pc.imag[1:] = sc
    if extra is not None:  # a variance on both positions: F diag(e, e, 0) F^T is itself
        at, variance = extra
        pp.real[1:][at] += variance
        pp.imag[1:][at] += variance
    uv[0] = complex(cov0[0, 2], cov0[1, 2])
    pp[0] = complex(cov0[0, 0], cov0[1, 1])
    pc[0] = complex(cov0[0, 1], cov0[2, 2])
    for zi in z:
        np.cumsum(zi, out=zi)
    if out is None:
        out = np.empty((n, 3, 3))
    k = slice(skip, None)
    o = out[k]
    x, y = xr[k], yr[k]
    su, sv, c = uv.real[k], uv.imag[k], pc.imag[k]
    t1, t2 = t1[k], t2[k]
    s02 = np.multiply(y, c, out=t1)
    np.subtract(su, s02, out=o[:, 0, 2])  # U - y C
    s02 = o[:, 0, 2]
    s12 = np.multiply(x, c, out=t2)
    np.add(sv, s12, out=o[:, 1, 2])  # V + x C
    s12 = o[:, 1, 2]
    t = np.add(su, s02, out=t1)  # s00 = P00 - y (U + s02)
    t *= y
    np.subtract(pp.real[k], t, out=o[:, 0, 0])
    t = np.add(sv, s12, out=t2)  # s11 = P11 + x (V + s12)
    t *= x
    np.add(pp.imag[k], t, out=o[:, 1, 1])
    t = np.multiply(x, s02, out=t1)  # s01 = P01 + x s02 - y V
    t += pc.real[k]
    t -= np.multiply(y, sv, out=t2)
    o[:, 0, 1] = t
    o[:, 1, 0] = t
    o[:, 2, 2] = c
    o[:, 2, 0] = s02
    o[:, 2, 1] = s12
    return out
