"""Dead-reckoning core: parameters, kinematics, integration, covariance, the odometry state
machine, its vectorised twin and the offline replay. No middleware here."""

from typing import TYPE_CHECKING

from .._lazy import lazy_exports

if TYPE_CHECKING:  # the names a type checker and a reader see; loaded on first use
    from .batch import INPUT_KINDS, integrate_batch
    from .covariance import batch_covariance, propagate, step_noise, to_matrix
    from .encoders import tick_difference, tick_increments, wrap_counter
    from .gyro import GyroHeadingFilter, GyroPairing, HeadingStep
    from .integration import METHODS, increment_jacobian, pose_increment, step_terms, wrap_angle
    from .kinematics import DiffDriveKinematics
    from .offline import (
        BATCH_ABOVE,
        ENGINES,
        choose_engine,
        format_defaults,
        fuses_gyro,
        replay,
        without_stray_stamps,
    )
    from .parameters import KinematicsParameters, LocalisationParameters, Section, checked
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

__getattr__ = lazy_exports(
    __name__,
    {
        "INPUT_KINDS": "batch",
        "integrate_batch": "batch",
        "batch_covariance": "covariance",
        "propagate": "covariance",
        "step_noise": "covariance",
        "to_matrix": "covariance",
        "tick_difference": "encoders",
        "tick_increments": "encoders",
        "wrap_counter": "encoders",
        "GyroHeadingFilter": "gyro",
        "GyroPairing": "gyro",
        "HeadingStep": "gyro",
        "METHODS": "integration",
        "increment_jacobian": "integration",
        "pose_increment": "integration",
        "step_terms": "integration",
        "wrap_angle": "integration",
        "DiffDriveKinematics": "kinematics",
        "KinematicsParameters": "parameters",
        "LocalisationParameters": "parameters",
        "Section": "parameters",
        "checked": "parameters",
        "BATCH_ABOVE": "offline",
        "ENGINES": "offline",
        "choose_engine": "offline",
        "format_defaults": "offline",
        "fuses_gyro": "offline",
        "replay": "offline",
        "without_stray_stamps": "offline",
        "STATUS_CODE": "wheel_odometry",
        "UNTRACKED": "wheel_odometry",
        "Status": "wheel_odometry",
        "Update": "wheel_odometry",
        "WheelOdometry": "wheel_odometry",
        "classify_interval": "wheel_odometry",
        "corrected_twist": "wheel_odometry",
        "integrate_samples": "wheel_odometry",
    },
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
    "without_stray_stamps",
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
