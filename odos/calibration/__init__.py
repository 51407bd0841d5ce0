"""Calibration of the odometry's systematic errors from a pose reference. Pure: numpy only."""

from .gyro import calibrate_gyro
from .needs import requirements
from .noise import WheelNoise, estimate_wheel_noise
from .timing import (
    estimate_time_offset,
    needed_for_offset,
    refine_time_offset,
    yaw_rate_of_log,
)
from .twist import calibrate_twist, calibrate_twist_runs, twist_as_wheel_angles
from .umbmark import UmbmarkResult, UmbmarkRun, umbmark
from .wheels import (
    MAX_CONDITION,
    CalibrationError,
    Estimate,
    FitRun,
    WheelCalibration,
    calibrate_wheel_runs,
    calibrate_wheels,
    wheel_increments,
)

__all__ = [
    "MAX_CONDITION",
    "CalibrationError",
    "Estimate",
    "FitRun",
    "UmbmarkResult",
    "UmbmarkRun",
    "WheelCalibration",
    "WheelNoise",
    "calibrate_gyro",
    "calibrate_twist",
    "calibrate_twist_runs",
    "calibrate_wheel_runs",
    "calibrate_wheels",
    "estimate_time_offset",
    "estimate_wheel_noise",
    "needed_for_offset",
    "refine_time_offset",
    "requirements",
    "twist_as_wheel_angles",
    "umbmark",
    "wheel_increments",
    "yaw_rate_of_log",
]
