"""rosbag2 (MCAP) with ROS 2 types in CDR: writing recordings and reading them back (rosbags)."""

from ..ros2.cdr import WHEEL_ENCODERS
from .rosbag import (
    BagError,
    BagWriter,
    bag_info,
    from_ros,
    read_bag,
    read_imu_bag,
    reindex_bag,
    to_ros,
    typestore,
)

__all__ = [
    "WHEEL_ENCODERS",
    "BagError",
    "BagWriter",
    "bag_info",
    "from_ros",
    "read_bag",
    "read_imu_bag",
    "reindex_bag",
    "to_ros",
    "typestore",
]
