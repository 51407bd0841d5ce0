"""One step of planar dead reckoning, for a scalar or for numpy arrays of steps alike.

Given the heading theta before the step, the arc length ds and the heading change dtheta:
- ``euler``: dx = ds cos(theta), the course's formula (first order);
- ``rk2``: dx = ds cos(theta + dtheta/2), the midpoint heading (second order);
- ``exact``: dx = ds cos(theta + dtheta/2) sinc(dtheta/2), the chord of the circular arc, exact
  for constant wheel speeds over the step. sinc is evaluated by its Taylor series near 0, so
  the formula is smooth through dtheta = 0 (no branch, no jump, unlike diff_drive_controller's
  switch to Euler below 1e-6 rad).
The same functions serve the live service (scalars) and the vectorised replay (arrays).
"""

from __future__ import annotations

import math

import numpy as np

from ..geometry import wrap_angle  # noqa: F401 (re-exported: the heading's wrap)

METHODS = ("exact", "rk2", "euler")
_SMALL = 1e-3  # |u| below this uses the series; its truncation error is below 1e-21
#: arrays whose |u| all stay below this take the longer series (truncation below 1e-17: the
#: float rounding itself), four times cheaper than numpy's sin and cos
_SERIES = 0.05


def _sinc_and_derivative(u):
    """sin(u)/u and its derivative, smooth at u = 0. A Python float takes the math module
    (the live path: one step at a time, where numpy's per-call overhead dominates); an array
    takes numpy. Same formulas, same switch point."""
    if isinstance(u, float):
        if abs(u) < _SMALL:
            u2 = u * u
            return 1.0 - u2 / 6.0 + u2 * u2 / 120.0, -u / 3.0 + u * u2 / 30.0
        su, cu = math.sin(u), math.cos(u)
        return su / u, (u * cu - su) / (u * u)
    u = np.asarray(u, dtype=float)
    small = np.abs(u) < _SMALL
    if len(u) and np.abs(u).max() < _SERIES:  # the usual chunk: steps of a few degrees
        u2 = u * u  # the series to u^8 and u^7: truncation below 1e-17, no sin or cos needed
        s = 1.0 + u2 * (-1 / 6 + u2 * (1 / 120 + u2 * (-1 / 5040 + u2 * (1 / 362880))))
        ds = u * (-1 / 3 + u2 * (1 / 30 + u2 * (-1 / 840 + u2 * (1 / 45360))))
        return s, ds
    us = np.where(small, 1.0, u)
    u2 = u * u
    su = np.sin(us)  # once: the transcendental functions are most of this function's time
    s = np.where(small, 1.0 - u2 / 6.0 + u2 * u2 / 120.0, su / us)
    ds = np.where(small, -u / 3.0 + u * u2 / 30.0, (us * np.cos(us) - su) / (us * us))
    return s, ds


def _terms(theta, dtheta, method: str):
    """(heading of the chord a = theta + c dtheta, c, chord factor S, dS/du)."""
    if method == "euler":
        return theta, 0.0, 1.0, 0.0
    if method == "rk2":
        return theta + 0.5 * dtheta, 0.5, 1.0, 0.0
    if method == "exact":
        s, sd = _sinc_and_derivative(0.5 * dtheta)
        return theta + 0.5 * dtheta, 0.5, s, sd
    raise ValueError(f"integration_method: {method!r} is not one of {', '.join(METHODS)}")


#: rows of the scratch array :func:`step_terms` takes for arrays of steps
STEP_TERMS_ROWS = 11


def step_terms(theta, ds, dtheta, method: str = "exact", work: np.ndarray | None = None):
    """One step's increment and its Jacobian, computed once:
    (dx, dy, dx_ds, dx_dtheta, dy_ds, dy_dtheta), odom frame.

    Arrays of steps are written into ``work`` (STEP_TERMS_ROWS x len(ds), reused by the caller
    from chunk to chunk; the results are views of it): the same formulas, regrouped so each
    operation writes into a buffer that already exists (a fresh temporary per operation costs
    more in page faults than the arithmetic)."""
    if not isinstance(theta, float):
        return _step_terms_arrays(theta, ds, dtheta, method, work)
    a, c, s, sd = _terms(theta, dtheta, method)
    if isinstance(a, float):
        ca, sa = math.cos(a), math.sin(a)
    else:
        ca, sa = np.cos(a), np.sin(a)
    # d/d(dtheta) of ds*cos(a)*S(dtheta/2), with a = theta + c*dtheta
    dx_dth = ds * (-sa * c * s + ca * 0.5 * sd)
    dy_dth = ds * (ca * c * s + sa * 0.5 * sd)
    return ds * ca * s, ds * sa * s, ca * s, dx_dth, sa * s, dy_dth


def pose_increment(theta, ds, dtheta, method: str = "exact"):
    """(dx, dy) in the odom frame of one step."""
    return step_terms(theta, ds, dtheta, method)[:2]


def increment_jacobian(theta, ds, dtheta, method: str = "exact"):
    """Partial derivatives of (dx, dy) with respect to (ds, dtheta):
    returns (dx_ds, dx_dtheta, dy_ds, dy_dtheta)."""
    return step_terms(theta, ds, dtheta, method)[2:]


def _sinc_series(u: np.ndarray, umax: float, s: np.ndarray, sd: np.ndarray, u2: np.ndarray):
    """sin(u)/u and its derivative by their Taylor series, cut where the first term left out
    is below 1e-17 for |u| <= umax (< _SERIES): the rounding of the float itself. A log at
    100 Hz turns a few milliradians a sample and needs three terms, not five."""
    terms = 1
    while umax ** (2 * terms) / math.factorial(2 * terms + 1) >= 1e-17:
        terms += 1
    c = [(-1) ** k / math.factorial(2 * k + 1) for k in range(terms)]  # sin(u)/u
    d = [(-1) ** k * 2 * k / math.factorial(2 * k + 1) for k in range(terms)]  # its derivative
    if terms == 1:
        s.fill(1.0)
        sd.fill(0.0)
        return
    np.multiply(u, u, out=u2)
    np.multiply(u2, c[-1], out=s)  # Horner's scheme, in place
    for ck in reversed(c[1:-1]):
        s += ck
        s *= u2
    s += c[0]
    if terms == 2:
        np.multiply(u, d[1], out=sd)
        return
    np.multiply(u2, d[-1], out=sd)
    for dk in reversed(d[2:-1]):
        sd += dk
        sd *= u2
    sd += d[1]
    sd *= u


def _step_terms_arrays(theta, ds, dtheta, method: str, work):
    theta, ds, dtheta = (np.asarray(v, dtype=float) for v in (theta, ds, dtheta))
    n = len(ds)
    if work is None:
        work = np.empty((STEP_TERMS_ROWS, n))
    w = work if isinstance(work, (list, tuple)) else work[:, :n]
    dx, dy, dx_ds, dx_dth, dy_ds, dy_dth, a, ca, sa, s, sd = w
    if method not in METHODS:
        raise ValueError(f"integration_method: {method!r} is not one of {', '.join(METHODS)}")
    if method == "euler":  # a = theta, S = 1: no derivative through the heading change
        np.cos(theta, out=ca)
        np.sin(theta, out=sa)
        dx_dth.fill(0.0)
        dy_dth.fill(0.0)
        return np.multiply(ds, ca, out=dx), np.multiply(ds, sa, out=dy), ca, dx_dth, sa, dy_dth
    u = np.multiply(dtheta, 0.5, out=s if method == "rk2" else dx_ds)  # written last
    np.add(theta, u, out=a)  # the chord's heading, theta + dtheta / 2
    np.cos(a, out=ca)
    np.sin(a, out=sa)
    h = np.multiply(ds, 0.5, out=a)  # a is no longer needed
    if method == "rk2":  # S = 1, dS/du = 0
        np.multiply(h, sa, out=dx_dth)
        np.negative(dx_dth, out=dx_dth)
        np.multiply(h, ca, out=dy_dth)
        return np.multiply(ds, ca, out=dx), np.multiply(ds, sa, out=dy), ca, dx_dth, sa, dy_dth
    umax = max(u.max(), -u.min()) if n else 0.0
    if umax < _SERIES:  # the usual chunk: steps of a few degrees at most; no sin or cos needed
        _sinc_series(u, umax, s, sd, dx)
    else:  # large steps: sin and cos
        s[:], sd[:] = _sinc_and_derivative(u)
    np.multiply(ca, s, out=dx_ds)
    np.multiply(sa, s, out=dy_ds)
    # dx/d(dtheta) = ds/2 (cos(a) S' - sin(a) S), dy/d(dtheta) = ds/2 (sin(a) S' + cos(a) S)
    np.multiply(ca, sd, out=dx_dth)
    dx_dth -= dy_ds
    dx_dth *= h
    np.multiply(sa, sd, out=dy_dth)
    dy_dth += dx_ds
    dy_dth *= h
    np.multiply(ds, dx_ds, out=dx)
    np.multiply(ds, dy_ds, out=dy)
    return dx, dy, dx_ds, dx_dth, dy_ds, dy_dth
