"""UMBmark (Borenstein & Feng 1996) for a robot without motion capture: drive an L x L square by
odometry, clockwise and counter-clockwise, from the same start (heading +x, y left), and
measure the true end pose each time (a tape measure; the heading too where it can be measured).
eps = true - odometry. From the end heading errors (which have no first-order error):
eps_theta_cw = 4 alpha + 4 beta, eps_theta_ccw = 4 beta - 4 alpha, so
alpha = (eps_cw - eps_ccw) / 8 (the separation error), beta = (eps_cw + eps_ccw) / 8 (the
unequal wheels); E_b = (pi/2) / (pi/2 - alpha), k = beta E_b b / (2 L), E_d = (1 + k) / (1 - k).
Without headings, the positions give alpha and beta with the original (first-order) formulas.
A closed square cannot see the mean-radius scale: measure it with a straight run.
Multipliers (diff_drive_controller's): left = 2 / (E_d + 1), right = 2 / (1 / E_d + 1),
separation = E_b; all times the straight run's scale."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..odometry.parameters import MAX_MULTIPLIER, MIN_MULTIPLIER
from .wheels import CalibrationError


@dataclass(frozen=True)
class UmbmarkRun:
    direction: str  # "cw" (right turns) or "ccw"
    x: float  # true end position minus the odometry's (m)
    y: float
    theta: float | None = None  # true end heading minus the odometry's (rad), if measured


@dataclass(frozen=True)
class UmbmarkResult:
    e_d: float  # actual right / left wheel diameter
    e_b: float  # actual / nominal wheelbase
    right_wheel_radius_multiplier: float
    left_wheel_radius_multiplier: float
    wheel_separation_multiplier: float


def umbmark(
    runs: list[UmbmarkRun], side_m: float, wheel_separation_m: float, scale: float = 1.0
) -> UmbmarkResult:
    """E_d, E_b and the multipliers from the runs (several per direction are averaged). Every
    input is checked first (a side of 0 was a ZeroDivisionError, a NaN end error a file of
    NaN multipliers), and a result beyond what a wheel or a separation can be off by (a
    factor outside 0.5-2: centimetres given as metres) is refused, never written."""
    if not (math.isfinite(side_m) and side_m > 0.0):
        raise CalibrationError(f"--side {side_m!r}: the square's side is a length > 0, m")
    if not (math.isfinite(scale) and scale > 0.0):
        raise CalibrationError(f"--straight: the scale {scale!r} is not a ratio > 0")
    for r in runs:
        for name in ("x", "y", "theta"):
            value = getattr(r, name)
            if value is not None and not math.isfinite(value):
                raise CalibrationError(f"--{r.direction}: its {name} {value!r} is not a number")
    if len({r.theta is None for r in runs}) > 1:
        raise CalibrationError(
            "give the end heading (X,Y,DEGREES) of every run or of none: some have one"
        )
    by = {d: [r for r in runs if r.direction == d] for d in ("cw", "ccw")}
    if not by["cw"] or not by["ccw"]:
        raise CalibrationError("UMBmark needs runs in both directions (cw and ccw)")
    if any(r.direction not in by for r in runs):
        raise CalibrationError("a run's direction is neither cw nor ccw")

    def mean(d, field):
        values = [getattr(r, field) for r in by[d]]
        return None if any(v is None for v in values) else sum(values) / len(values)

    th_cw, th_ccw = mean("cw", "theta"), mean("ccw", "theta")
    L = side_m
    if th_cw is not None and th_ccw is not None:  # heading errors: exact to first order
        alpha = (th_cw - th_ccw) / 8
        beta = (th_cw + th_ccw) / 8
    else:  # positions only: the original formulas, averaged over x and y
        x_cw, y_cw = mean("cw", "x"), mean("cw", "y")
        x_ccw, y_ccw = mean("ccw", "x"), mean("ccw", "y")
        alpha = 0.5 * ((x_cw + x_ccw) / (-4 * L) + (y_cw - y_ccw) / (-4 * L))
        beta = 0.5 * ((x_cw - x_ccw) / (-4 * L) + (y_cw + y_ccw) / (-4 * L))
    e_b = (math.pi / 2) / (math.pi / 2 - alpha) if alpha < math.pi / 2 else math.inf
    k = beta * e_b * wheel_separation_m / (2 * L)
    e_d = (1 + k) / (1 - k) if k < 1 else math.inf
    for name, factor in (("E_d", e_d), ("E_b", e_b), ("the scale", scale)):
        if not MIN_MULTIPLIER <= factor <= MAX_MULTIPLIER:  # the range the services hold
            raise CalibrationError(
                f"the runs give {name} {factor:.4g}: beyond what a wheel or the separation is "
                f"off by ({MIN_MULTIPLIER:g}-{MAX_MULTIPLIER:g}); are the end errors in m, and "
                f"the side --side {L:g} m?"
            )
    return UmbmarkResult(e_d, e_b, scale * 2 / (1 / e_d + 1), scale * 2 / (e_d + 1), e_b * scale)
