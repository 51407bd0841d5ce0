"""Plots in place of rqt_plot: the XY path with covariance ellipses, x/y/theta and v/w against
time. matplotlib, headless (Agg) unless a live window is asked for."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import OdosError
from ..tf import wrap_angle
from ..trajectory import Trajectory, interpolate_pose
from ..trajectory.series import SERIES_BY_NAME, unwrapped_degrees


class PlotError(OdosError):
    """A plot that cannot be drawn (matplotlib missing: the message names the extra)."""


def pyplot():
    """matplotlib.pyplot, or a one-line error naming the extra that brings it (services and the
    Docker image do without it)."""
    try:
        import matplotlib.pyplot as plt
    except ImportError:
        raise PlotError("plots need matplotlib: pip install 'odos[plot]'") from None
    return plt


def use_agg() -> None:
    try:
        import matplotlib
    except ImportError:
        raise PlotError("plots need matplotlib: pip install 'odos[plot]'") from None
    matplotlib.use("Agg")


def covariance_ellipses(ax, x, y, cov, count: int = 12, sigma: float = 2.0, **style) -> None:
    """``sigma``-sigma ellipses of the (x, y) block at ``count`` points along the path."""
    from matplotlib.patches import Ellipse

    if cov is None or len(cov) == 0:
        return
    for k in np.unique(np.linspace(0, len(cov) - 1, count).astype(int)):
        vals, vecs = np.linalg.eigh(np.asarray(cov[k])[:2, :2])
        vals = np.maximum(vals, 0.0)
        angle = math.degrees(math.atan2(vecs[1, 1], vecs[0, 1]))
        ax.add_patch(
            Ellipse(
                (x[k], y[k]),
                2 * sigma * math.sqrt(vals[1]),
                2 * sigma * math.sqrt(vals[0]),
                angle=angle,
                fill=False,
                **({"color": "tab:orange", "lw": 0.8} | style),
            )
        )


#: One colour per kind of track, whatever the order or the source (live, bag, file), so odom is
#: the same blue and ground truth the same black in every plot.
TRACK_COLOURS = {"odom": "tab:blue", "ground_truth": "black", "ground truth": "black"}
_OTHER_COLOURS = ("tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")


def colour_of(name: str, index: int) -> str:
    """The colour of a track by what it is: the last part of its name (``run1:/puzzlebot/odom``
    is odom)."""
    kind = name.rsplit("/", 1)[-1].rsplit(":", 1)[-1]
    return TRACK_COLOURS.get(kind, TRACK_COLOURS.get(name, _OTHER_COLOURS[index % 6]))


#: the y labels of the pose figure: the series odos view's page plots too, in the same units
POSE_LABELS = tuple(SERIES_BY_NAME[n].label for n in ("x", "y", "yaw"))


def plot_series(
    series: list[Trajectory], out_prefix: str | Path, figures=None, wheels=None
) -> list[Path]:
    """Write <prefix>_xy.png, <prefix>_pose.png and <prefix>_twist.png, and with ``wheels``
    (series name -> (stamps s, wheel speeds rad/s), from joint_states) <prefix>_wheels.png, the
    same default series as odos view's page; returns the paths."""
    plt = pyplot()
    prefix = Path(out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    written = []
    figs = figures or {}
    fig = figs.get("xy") or plt.figure(figsize=(7, 6))
    fig.clf()
    ax = fig.add_subplot(111)
    colours = {s.name: colour_of(s.name, i) for i, s in enumerate(series)}
    for s in series:
        ax.plot(s.x, s.y, label=s.name, lw=1.2, color=colours[s.name])
        covariance_ellipses(ax, s.x, s.y, s.cov, color=colours[s.name], alpha=0.6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="x [m]", ylabel="y [m]", title="path (2-sigma ellipses)")
    ax.legend()
    ax.grid(True, alpha=0.3)
    written.append(_save(fig, prefix, "xy", figures))
    fig = figs.get("pose") or plt.figure(figsize=(9, 7))
    fig.clf()
    axes = fig.subplots(3, 1, sharex=True)
    t0 = min(float(s.t[0]) for s in series if len(s.t))
    for s in series:
        for ax, values, label in zip(
            axes,
            (s.x, s.y, unwrapped_degrees(s.theta)),
            POSE_LABELS,
            strict=False,
        ):
            ax.plot(s.t - t0, values, label=s.name, lw=1, color=colours[s.name])
            ax.set_ylabel(label)
            ax.grid(True, alpha=0.3)
    axes[0].legend()
    axes[-1].set_xlabel("time [s]")
    written.append(_save(fig, prefix, "pose", figures))
    with_twist = [s for s in series if s.v is not None]
    if with_twist:
        fig = figs.get("twist") or plt.figure(figsize=(9, 5))
        fig.clf()
        axes = fig.subplots(2, 1, sharex=True)
        for s in with_twist:
            axes[0].plot(s.t - t0, s.v, label=s.name, lw=1, color=colours[s.name])
            axes[1].plot(s.t - t0, s.w, label=s.name, lw=1, color=colours[s.name])
        axes[0].set_ylabel(SERIES_BY_NAME["v"].label)
        axes[1].set_ylabel(SERIES_BY_NAME["w"].label)
        axes[1].set_xlabel("time [s]")
        for ax in axes:
            ax.grid(True, alpha=0.3)
        axes[0].legend()
        written.append(_save(fig, prefix, "twist", figures))
    if wheels:
        fig = figs.get("wheels") or plt.figure(figsize=(9, 4))
        fig.clf()
        ax = fig.add_subplot(111)
        for i, (name, (t, values)) in enumerate(wheels.items()):
            label = SERIES_BY_NAME[name].label
            ax.plot(np.asarray(t) - t0, values, label=label, lw=1, color=colour_of(name, i))
        ax.set(xlabel="time [s]", ylabel="wheel speed [rad/s]", title="wheels (joint_states)")
        ax.grid(True, alpha=0.3)
        ax.legend()
        written.append(_save(fig, prefix, "wheels", figures))
    return written


def plot_fields(series: dict[str, tuple], out_prefix: str | Path, figure=None) -> Path:
    """rqt_plot's picture: every ``KEY:FIELD`` series (label -> (t s, values)) against time, on
    one axis; writes <prefix>_fields.png (or redraws ``figure``, a live window)."""
    plt = pyplot()
    prefix = Path(out_prefix)
    prefix.parent.mkdir(parents=True, exist_ok=True)
    fig = figure or plt.figure(figsize=(9, 5))
    fig.clf()
    ax = fig.add_subplot(111)
    for i, (label, (t, values)) in enumerate(series.items()):
        ax.plot(t, values, label=label, lw=1, color=colour_of(label, i))
    ax.set(xlabel="time [s]", title="odos plot")
    ax.grid(True, alpha=0.3)
    if series:
        ax.legend(loc="upper left")
    return _save(fig, prefix, "fields", figure)


def _save(fig, prefix: Path, what: str, live) -> Path:
    fig.tight_layout()
    path = prefix.with_name(f"{prefix.name}_{what}.png")
    if live is None:
        fig.savefig(path, dpi=100)
        plt = pyplot()
        plt.close(fig)
    else:
        fig.canvas.draw_idle()
    return path


def plot_evaluation(est: Trajectory, ref: Trajectory, out: str, title: str = "", cov=None) -> None:
    """Both paths (with covariance ellipses when given, (n, 3, 3)) and the error over time."""
    use_agg()
    plt = pyplot()

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    ax1.plot(ref.x, ref.y, label="ground truth", color="black", lw=1)
    ax1.plot(est.x, est.y, label="estimate", color="tab:blue", lw=1)
    ax1.plot(ref.x[:1], ref.y[:1], "go", label="start")
    covariance_ellipses(ax1, est.x, est.y, cov)
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.set_xlabel("x [m]")
    ax1.set_ylabel("y [m]")
    ax1.legend()
    ax1.set_title(title or "path")
    ax2.plot(est.t - est.t[0], np.hypot(est.x - ref.x, est.y - ref.y), color="tab:red")
    ax2.set_xlabel("time [s]")
    ax2.set_ylabel("position error [m]")
    ax2.set_title("error over time")
    ax2.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def _paths_and_errors(
    ref: Trajectory, tracks, error_of, error_label: str, path_title: str, error_title: str, out: str
) -> None:
    """Left: the reference's path and each track's; right: each track's error over time.
    ``tracks``: (path label, error label, trajectory); ``error_of(traj, ref)`` the error at each
    of traj's stamps."""
    use_agg()
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5))
    ax1.plot(ref.x, ref.y, label="ground truth", color="black", lw=1)
    for (path_label, error_label_, traj), colour in zip(
        tracks, ("tab:red", "tab:blue", "tab:green", "tab:orange"), strict=False
    ):
        ax1.plot(traj.x, traj.y, label=path_label, color=colour, lw=1)
        ax2.plot(traj.t - traj.t[0], error_of(traj, ref), label=error_label_, color=colour, lw=1)
    ax1.set_aspect("equal", adjustable="datalim")
    ax1.set(xlabel="x [m]", ylabel="y [m]", title=path_title)
    ax1.legend()
    ax2.set(xlabel="time [s]", ylabel=error_label, title=error_title)
    ax2.grid(True, alpha=0.3)
    ax2.legend()
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def plot_calibration(
    before: Trajectory, after: Trajectory, ref: Trajectory, out: str, title: str = ""
) -> None:
    """The part not fitted: ground truth, the estimate before and after calibration, and both
    position errors over time."""

    def position_error(traj, ref):
        at = interpolate_pose(ref, traj.t)
        return np.hypot(traj.x - at.x, traj.y - at.y)

    _paths_and_errors(
        ref,
        [("before calibration", "before", before), ("after calibration", "after", after)],
        position_error,
        "position error [m]",
        title or "held-out part",
        "error on the part not fitted",
        out,
    )


def plot_heading_fusion(
    truth: Trajectory, estimates: dict[str, Trajectory], out: str, title: str = ""
) -> None:
    """Paths against the truth, and each estimate's heading error over time (deg)."""

    def heading_error(traj, ref):
        return np.degrees(wrap_angle(traj.theta - interpolate_pose(ref, traj.t).theta))

    _paths_and_errors(
        truth,
        [(label, label, traj) for label, traj in estimates.items()],
        heading_error,
        "heading error [deg]",
        title or "paths",
        "heading error",
        out,
    )
