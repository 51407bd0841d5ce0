"""Calibration of the odometry's systematic errors from a pose reference. Pure: numpy only."""

from .twist import calibrate_twist
from .umbmark import UmbmarkResult, UmbmarkRun, umbmark
from .timing import estimate_time_offset, yaw_rate_of_log
from .wheels import (MAX_CONDITION, CalibrationError, Estimate, WheelCalibration,
                     calibrate_wheels, wheel_increments)

__all__ = ["UmbmarkResult", "UmbmarkRun", "umbmark", "calibrate_twist", "estimate_time_offset", "yaw_rate_of_log", "MAX_CONDITION", "CalibrationError", "Estimate", "WheelCalibration",
           "calibrate_wheels", "wheel_increments"]
