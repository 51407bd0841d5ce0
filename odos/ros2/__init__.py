"""ROS 2 on the wire, pure (no Zenoh import): the rmw_zenoh and zenoh-bridge-ros2dds formats
(keys, attachment, liveliness tokens, QoS, GIDs), CDR through rosbags, the topics odos speaks,
and the right/left wheel pairing. The Zenoh side is odos.runtime.ros2."""

from typing import TYPE_CHECKING

from .._lazy import lazy_exports

if TYPE_CHECKING:  # the names a type checker and a reader see; loaded on first use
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
        encode_attachment,
        endpoint_token,
        gid_of,
        mangle,
        node_token,
        qos_of_topic,
        rmw_zenoh_key,
        source_timestamp_ns,
    )

__getattr__ = lazy_exports(
    __name__,
    {
        "CdrError": "cdr",
        "decode": "cdr",
        "encode": "cdr",
        "typestore": "cdr",
        "PairingError": "pairing",
        "WheelPair": "pairing",
        "WheelPairer": "pairing",
        "Ros2Parameters": "parameters",
        "Ros2Topics": "topics",
        "RosTopic": "topics",
        "check_bridge_keys": "topics",
        "domain_id": "topics",
        "output_namespace": "topics",
        "ros2_topics": "topics",
        "RELIABLE_10": "wire",
        "SENSOR_DATA": "wire",
        "TRANSIENT_LOCAL_1": "wire",
        "TYPE_HASHES": "wire",
        "Attachment": "wire",
        "AttachmentError": "wire",
        "QosProfile": "wire",
        "bridge_key": "wire",
        "dds_type_name": "wire",
        "encode_attachment": "wire",
        "endpoint_token": "wire",
        "gid_of": "wire",
        "mangle": "wire",
        "node_token": "wire",
        "qos_of_topic": "wire",
        "rmw_zenoh_key": "wire",
        "source_timestamp_ns": "wire",
    },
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
    "encode_attachment",
    "endpoint_token",
    "gid_of",
    "mangle",
    "node_token",
    "qos_of_topic",
    "rmw_zenoh_key",
    "source_timestamp_ns",
]
