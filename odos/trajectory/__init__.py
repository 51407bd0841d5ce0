"""Pose tracks: the one Trajectory type, its readers and writers (TUM, odos CSV, MRCLAM, wheel
logs) and the error metrics (evo's definitions). Pure: no middleware."""

from .io import (
    CSV_COLUMNS,
    CSV_HEADER,
    ImuLog,
    LogFormatError,
    WheelLog,
    interpolate_pose,
    read_imu_log,
    read_pose_log,
    read_wheel_log,
    write_csv,
    write_npz,
    write_tum,
)
from .metrics import Metrics, align_start, evaluate, rpe_pairs
from .trajectory import Trajectory

__all__ = [
    "CSV_COLUMNS",
    "CSV_HEADER",
    "ImuLog",
    "LogFormatError",
    "WheelLog",
    "interpolate_pose",
    "read_imu_log",
    "read_pose_log",
    "read_wheel_log",
    "write_csv",
    "write_npz",
    "write_tum",
    "Metrics",
    "align_start",
    "evaluate",
    "rpe_pairs",
    "Trajectory",
]
