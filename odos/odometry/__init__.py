"""Dead-reckoning core: parameters, kinematics, integration, covariance, the odometry state
machine, its vectorised twin and the offline replay. No middleware here."""

from .batch import INPUT_KINDS, integrate_batch
from .covariance import batch_covariance, propagate, step_noise, to_matrix
from .encoders import tick_difference, tick_increments, wrap_counter
from .gyro import GyroHeadingFilter, GyroPairing, HeadingStep
from .integration import METHODS, increment_jacobian, pose_increment, step_terms, wrap_angle
from .kinematics import DiffDriveKinematics
from .parameters import KinematicsParameters, LocalisationParameters, Section, checked
from .replay import BATCH_ABOVE, ENGINES, choose_engine, format_defaults, fuses_gyro, replay
from .wheel_odometry import (
    STATUS_CODE,
    UNTRACKED,
    Status,
    Update,
    WheelOdometry,
    classify_interval,
    corrected_twist,
    integrate_samples,
)

__all__ = [
    "UNTRACKED",
    "INPUT_KINDS",
    "integrate_batch",
    "batch_covariance",
    "propagate",
    "step_noise",
    "to_matrix",
    "tick_difference",
    "tick_increments",
    "wrap_counter",
    "METHODS",
    "increment_jacobian",
    "pose_increment",
    "step_terms",
    "wrap_angle",
    "DiffDriveKinematics",
    "KinematicsParameters",
    "LocalisationParameters",
    "Section",
    "checked",
    "BATCH_ABOVE",
    "ENGINES",
    "choose_engine",
    "replay",
    "format_defaults",
    "STATUS_CODE",
    "Status",
    "Update",
    "WheelOdometry",
    "classify_interval",
    "corrected_twist",
    "integrate_samples",
    "GyroHeadingFilter",
    "GyroPairing",
    "HeadingStep",
    "fuses_gyro",
]
