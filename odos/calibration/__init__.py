"""Calibration of the odometry's systematic errors from a pose reference. Pure: numpy only."""

from .wheels import (MAX_CONDITION, CalibrationError, Estimate, WheelCalibration,
                     calibrate_wheels, wheel_increments)

__all__ = ["MAX_CONDITION", "CalibrationError", "Estimate", "WheelCalibration",
           "calibrate_wheels", "wheel_increments"]
