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

import numpy as np

METHODS = ("exact", "rk2", "euler")
_SMALL = 1e-3  # |u| below this uses the series; its truncation error is below 1e-21


def _sinc_and_derivative(u):
    """sin(u)/u and its derivative, smooth at u = 0."""
    u = np.asarray(u, dtype=float)
    small = np.abs(u) < _SMALL
    us = np.where(small, 1.0, u)
    u2 = u * u
    s = np.where(small, 1.0 - u2 / 6.0 + u2 * u2 / 120.0, np.sin(us) / us)
    ds = np.where(small, -u / 3.0 + u * u2 / 30.0, (us * np.cos(us) - np.sin(us)) / (us * us))
    return s, ds


def _terms(theta, dtheta, method: str):
    if method == "euler":
        return theta, 0.0, 1.0, 0.0
    if method == "rk2":
        return theta + 0.5 * dtheta, 0.5, 1.0, 0.0
    if method == "exact":
        s, sd = _sinc_and_derivative(0.5 * dtheta)
        return theta + 0.5 * dtheta, 0.5, s, sd
    raise ValueError(f"integration_method: {method!r} is not one of {', '.join(METHODS)}")


def pose_increment(theta, ds, dtheta, method: str = "exact"):
    """(dx, dy) in the odom frame of one step."""
    a, _, s, _ = _terms(theta, dtheta, method)
    return ds * np.cos(a) * s, ds * np.sin(a) * s


def increment_jacobian(theta, ds, dtheta, method: str = "exact"):
    """Partial derivatives of (dx, dy) with respect to (ds, dtheta):
    returns (dx_ds, dx_dtheta, dy_ds, dy_dtheta)."""
    a, c, s, sd = _terms(theta, dtheta, method)
    ca, sa = np.cos(a), np.sin(a)
    # d/d(dtheta) of ds*cos(a)*S(dtheta/2), with a = theta + c*dtheta
    dx_dth = ds * (-sa * c * s + ca * 0.5 * sd)
    dy_dth = ds * (ca * c * s + sa * 0.5 * sd)
    return ca * s, dx_dth, sa * s, dy_dth


def wrap_angle(theta):
    """Into [-pi, pi)."""
    return (np.asarray(theta) + np.pi) % (2.0 * np.pi) - np.pi
