"""Dead-reckoning core: kinematics, integration, covariance, the odometry state machine and its
vectorised twin. No middleware here."""

from .batch import INPUT_KINDS, Trajectory, integrate_batch
from .covariance import batch_covariance, propagate, step_noise, to_matrix
from .integration import METHODS, increment_jacobian, pose_increment, step_terms, wrap_angle
from .kinematics import DiffDriveKinematics
from .odometry import (OdometryConfig, Status, Update, WheelOdometry, classify_interval,
                       tick_difference)

__all__ = [
    "INPUT_KINDS", "Trajectory", "integrate_batch", "batch_covariance", "propagate",
    "step_noise", "to_matrix", "step_terms", "METHODS", "increment_jacobian", "pose_increment", "wrap_angle",
    "DiffDriveKinematics", "OdometryConfig", "Status", "Update", "WheelOdometry",
    "classify_interval", "tick_difference",
]
