"""Readers and writers of trajectory and wheel logs. No middleware here.

Inputs (time in seconds):
- CSV with a header: ``t,wr,wl`` (wheel speeds, rad/s), ``t,ticks_r,ticks_l`` (cumulative ticks),
  ``t,phi_r,phi_l`` (cumulative wheel angles, rad) or ``t,v,w`` (body twist, m/s and rad/s);
- MRCLAM ``RobotN_Odometry.dat`` (t, v, w) and ``RobotN_Groundtruth.dat`` (t, x, y, heading);
- TUM trajectories ``t x y z qx qy qz qw``;
- gyro logs ``t,gz`` (yaw rate, rad/s, the mean over the interval before each stamp), or a
  fourth column ``gz`` of a wheel CSV (its own stamps are the wheels').
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import OdosError
from ..geometry import wrap_angle, yaw_from_quaternion
from .trajectory import Trajectory

CSV_COLUMNS = {
    ("t", "wr", "wl"): "speeds",
    ("t", "ticks_r", "ticks_l"): "ticks",
    ("t", "phi_r", "phi_l"): "angles",
    ("t", "v", "w"): "twist",
}


class LogFormatError(OdosError, ValueError):
    """A file that is not in the format it was taken for; the message names the file."""


@dataclass
class WheelLog:
    kind: str  # speeds, ticks, angles or twist (see odos.odometry.INPUT_KINDS)
    t: np.ndarray
    right: np.ndarray  # wr, ticks_r, phi_r or v
    left: np.ndarray  # wl, ticks_l, phi_l or w
    #: the log holds commands, not measurements (MRCLAM): each holds until the next sample
    holds_commands: bool = False
    #: a gyro recorded with the wheels (a ``gz`` column), if any
    imu: ImuLog | None = None


@dataclass
class ImuLog:
    """Yaw rates: stamps (s) and gz (rad/s)."""

    t: np.ndarray
    gz: np.ndarray


def read_imu_log(path: str | Path) -> ImuLog:
    """``t,gz`` CSV, or the ``gz`` column of a wheel CSV."""
    path = Path(path)
    text = _read_text(path)
    header, _, body = text.partition("\n")
    cols = [c.strip() for c in header.split(",")]
    if cols[:1] != ["t"] or "gz" not in cols:
        raise LogFormatError(
            f"{path}: header {header.strip()!r} has no t and gz columns "
            f"(t,gz or a wheel log with a gz column)"
        )
    data = _numbers(body, len(cols), path)
    return ImuLog(data[:, 0], data[:, cols.index("gz")])


def _numbers(text: str, columns: int, path: Path) -> np.ndarray:
    """Whitespace or comma separated numbers, parsed in C (fast for 10-million-line logs)."""
    flat = np.fromstring(text.replace(",", " "), sep=" ")  # noqa: NPY201 (text mode is supported)
    if flat.size % columns:
        raise LogFormatError(f"{path}: expected {columns} numbers per line")
    return flat.reshape(-1, columns)


def _strip_comments(text: str) -> str:
    return "\n".join(line for line in text.splitlines() if not line.lstrip().startswith("#"))


def _read_text(path: Path) -> str:
    try:
        return path.read_text()
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read ({exc.strerror})") from None


def _is_mrclam(text: str) -> bool:
    """MRCLAM files open with the dataset's name in their comment header."""
    return "UTIAS Multi-Robot" in text[:400]


def read_wheel_log(path: str | Path) -> WheelLog:
    path = Path(path)
    text = _read_text(path)
    if _is_mrclam(text):
        if "forward velocity" not in text[:400]:
            raise LogFormatError(f"{path}: an MRCLAM file, but not an Odometry.dat (t, v, w)")
        data = _numbers(_strip_comments(text), 3, path)
        return WheelLog("twist", data[:, 0], data[:, 1], data[:, 2], holds_commands=True)
    header, _, body = text.partition("\n")
    cols = tuple(c.strip() for c in header.split(","))
    with_gyro = len(cols) == 4 and cols[3] == "gz"
    kind = CSV_COLUMNS.get(cols[:3] if with_gyro else cols)
    if kind is None:
        known = " or ".join(",".join(c) for c in CSV_COLUMNS)
        raise LogFormatError(
            f"{path}: header {header.strip()!r} is none of {known} "
            f"(each optionally with a fourth column gz)"
        )
    data = _numbers(body, 4 if with_gyro else 3, path)
    imu = ImuLog(data[:, 0], data[:, 3]) if with_gyro else None
    if kind == "ticks":
        return WheelLog(
            kind, data[:, 0], data[:, 1].astype(np.int64), data[:, 2].astype(np.int64), imu=imu
        )
    return WheelLog(kind, data[:, 0], data[:, 1], data[:, 2], imu=imu)


def read_pose_log(path: str | Path) -> Trajectory:
    """A TUM file, an MRCLAM Groundtruth.dat or an odos replay CSV."""
    path = Path(path)
    text = _read_text(path)
    if _is_mrclam(text):
        data = _numbers(_strip_comments(text), 4, path)
        return Trajectory(data[:, 0], data[:, 1], data[:, 2], data[:, 3], name=path.name)
    if text.startswith("t,x,y,theta"):
        header, _, body = text.partition("\n")
        names = [c.strip() for c in header.split(",")]
        data = _numbers(body, len(names), path)
        traj = Trajectory(data[:, 0], data[:, 1], data[:, 2], data[:, 3], name=path.name)
        if names == CSV_HEADER.split(","):  # odos replay's CSV: twist and covariance too
            traj.v, traj.w = data[:, 4], data[:, 5]
            c = data[:, 6:12]
            traj.cov = np.stack([c[:, [0, 1, 2]], c[:, [1, 3, 4]], c[:, [2, 4, 5]]], axis=1)
        return traj
    data = _numbers(_strip_comments(text), 8, path)
    yaw = yaw_from_quaternion(data[:, 4], data[:, 5], data[:, 6], data[:, 7])
    return Trajectory(data[:, 0], data[:, 1], data[:, 2], yaw, name=path.name)


def write_tum(path: str | Path, traj: Trajectory) -> None:
    """TUM: t x y z qx qy qz qw (planar: z = qx = qy = 0)."""
    half = np.asarray(traj.theta) / 2
    table = np.column_stack(
        [
            traj.t,
            traj.x,
            traj.y,
            np.zeros_like(half),
            np.zeros_like(half),
            np.zeros_like(half),
            np.sin(half),
            np.cos(half),
        ]
    )
    np.savetxt(path, table, fmt=["%.9f"] + ["%.9g"] * 7, delimiter=" ")


CSV_HEADER = "t,x,y,theta,v,w,cov_xx,cov_xy,cov_xtheta,cov_yy,cov_ytheta,cov_thetatheta"


def write_csv(path: str | Path, traj: Trajectory) -> None:
    """Pose, twist and the (x, y, theta) covariance's six entries, one row per pose."""
    cov = np.asarray(traj.cov)
    table = np.column_stack(
        [
            traj.t,
            traj.x,
            traj.y,
            traj.theta,
            traj.v,
            traj.w,
            cov[:, 0, 0],
            cov[:, 0, 1],
            cov[:, 0, 2],
            cov[:, 1, 1],
            cov[:, 1, 2],
            cov[:, 2, 2],
        ]
    )
    np.savetxt(
        path, table, fmt=["%.9f"] + ["%.12g"] * 11, delimiter=",", header=CSV_HEADER, comments=""
    )


def interpolate_pose(log: Trajectory, t: np.ndarray) -> Trajectory:
    """The pose at times t: linear in x, y and in the unwrapped heading."""
    order = np.argsort(log.t, kind="stable")
    ts, keep = np.unique(log.t[order], return_index=True)
    idx = order[keep]
    theta = np.unwrap(log.theta[idx])
    out_theta = np.interp(t, ts, theta)
    return Trajectory(
        np.asarray(t),
        np.interp(t, ts, log.x[idx]),
        np.interp(t, ts, log.y[idx]),
        wrap_angle(out_theta),
    )
