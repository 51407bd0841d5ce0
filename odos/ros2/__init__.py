"""ROS 2 on the wire, pure (no Zenoh import): the rmw_zenoh and zenoh-bridge-ros2dds formats
(keys, attachment, liveliness tokens, QoS, GIDs), CDR through rosbags, the topics odos speaks,
and the right/left wheel pairing. The Zenoh side is odos.runtime.ros2."""

from .cdr import CdrError, decode, encode, typestore
from .pairing import PairingError, WheelPair, WheelPairer
from .parameters import Ros2Parameters
from .topics import (
    Ros2Topics,
    RosTopic,
    check_bridge_keys,
    domain_id,
    output_namespace,
    ros2_topics,
)
from .wire import (
    RELIABLE_10,
    SENSOR_DATA,
    TRANSIENT_LOCAL_1,
    TYPE_HASHES,
    Attachment,
    AttachmentError,
    QosProfile,
    bridge_key,
    dds_type_name,
    endpoint_token,
    gid_of,
    mangle,
    node_token,
    qos_of_topic,
    rmw_zenoh_key,
)

__all__ = [
    "CdrError",
    "decode",
    "encode",
    "typestore",
    "PairingError",
    "WheelPair",
    "WheelPairer",
    "Ros2Parameters",
    "Ros2Topics",
    "RosTopic",
    "check_bridge_keys",
    "domain_id",
    "output_namespace",
    "ros2_topics",
    "RELIABLE_10",
    "SENSOR_DATA",
    "TRANSIENT_LOCAL_1",
    "TYPE_HASHES",
    "Attachment",
    "AttachmentError",
    "QosProfile",
    "bridge_key",
    "dds_type_name",
    "endpoint_token",
    "gid_of",
    "mangle",
    "node_token",
    "qos_of_topic",
    "rmw_zenoh_key",
]
