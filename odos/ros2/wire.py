"""The two ROS 2 wire formats on Zenoh, as pure functions: data keys, rmw_zenoh's attachment,
liveliness tokens, QoS strings and GIDs. Sources: ros2/rmw_zenoh docs/design.md and
rmw_zenoh_cpp/src/detail/liveliness_utils.cpp; eclipse-zenoh/zenoh-plugin-ros2dds (the bridge).

rmw_zenoh
- data key ``<domain>/<name without leading '/'>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>``;
- every sample carries a 33-byte attachment: int64 LE sequence number (from 1 per publisher),
  int64 LE source time (ns since the UNIX epoch), the byte 16, a 16-byte GID;
- the graph is liveliness tokens under ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/...``.
zenoh-bridge-ros2dds
- data key: the ROS name without its leading '/', under the bridge's ``namespace``; the payload
  is the CDR sample verbatim; no attachment, no tokens.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

#: RIHS01 type hashes (identical in Jazzy, Kilted and Rolling), from the official .msg files;
#: tests/unit/test_ros2_wire.py checks each against rosbags' independent hash_rihs01.
TYPE_HASHES = {
    "nav_msgs/msg/Odometry": (
        "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
    ),
    "tf2_msgs/msg/TFMessage": (
        "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
    ),
    "sensor_msgs/msg/JointState": (
        "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
    ),
    "geometry_msgs/msg/Twist": (
        "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
    ),
    "std_msgs/msg/Float32": (
        "RIHS01_7170d3d8f841f7be3172ce5f4f59f3a4d7f63b0447e8b33327601ad64d83d6e2"
    ),
    "sensor_msgs/msg/Imu": (
        "RIHS01_7d9a00ff131080897a5ec7e26e315954b8eae3353c3f995c55faf71574000b5b"
    ),
}

ATTACHMENT_SIZE = 33
_ATTACHMENT = struct.Struct("<qqB16s")
GID_SIZE = 16


class AttachmentError(ValueError):
    """An rmw_zenoh attachment that is missing or malformed (rmw_zenoh drops such samples)."""


def encode_attachment(sequence_number: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """One sample's 33 bytes, packed in one call (every CDR sample odos puts carries one)."""
    return _ATTACHMENT.pack(sequence_number, source_timestamp_ns, GID_SIZE, gid)


def _checked(raw: bytes | None) -> tuple[int, int, bytes]:
    if raw is None:
        raise AttachmentError("attachment: missing (rmw_zenoh puts one on every sample)")
    if len(raw) != ATTACHMENT_SIZE:
        raise AttachmentError(f"attachment: {len(raw)} bytes, expected {ATTACHMENT_SIZE}")
    seq, stamp, gid_len, gid = _ATTACHMENT.unpack(raw)
    if gid_len != GID_SIZE:
        raise AttachmentError(f"attachment: GID length byte {gid_len}, expected {GID_SIZE}")
    if seq < 0 or stamp <= 0:  # rmw_zenoh counts from 1; other peers from 0
        raise AttachmentError(f"attachment: sequence {seq} / source time {stamp} ns invalid")
    return seq, stamp, gid


def source_timestamp_ns(raw: bytes | None) -> int:
    """The sender's clock (ns since the UNIX epoch) of a checked attachment, as
    Attachment.decode(raw).source_timestamp_ns, without building the Attachment (every wheel
    sample of the robot comes through here)."""
    return _checked(raw)[1]


@dataclass(frozen=True)
class Attachment:
    sequence_number: int
    source_timestamp_ns: int  # the publisher's clock, ns since the UNIX epoch
    gid: bytes

    def encode(self) -> bytes:
        return encode_attachment(self.sequence_number, self.source_timestamp_ns, self.gid)

    @staticmethod
    def decode(raw: bytes | None) -> Attachment:
        return Attachment(*_checked(raw))


def dds_type_name(ros_type: str) -> str:
    """``nav_msgs/msg/Odometry`` -> ``nav_msgs::msg::dds_::Odometry_``."""
    package, kind, name = ros_type.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def rmw_zenoh_key(domain_id: int, topic: str, ros_type: str) -> str:
    """The data key of a topic in rmw_zenoh (inner '/' stay, the leading one goes)."""
    return f"{domain_id}/{topic.strip('/')}/{dds_type_name(ros_type)}/{TYPE_HASHES[ros_type]}"


def bridge_key(bridge_namespace: str, topic: str) -> str:
    """The key a zenoh-bridge-ros2dds with ``namespace`` maps a ROS topic to."""
    return "/".join(p for p in (bridge_namespace.strip("/"), topic.strip("/")) if p)


def mangle(name: str) -> str:
    """A ROS name inside a liveliness token: every '/' becomes '%'; empty or root is '%'."""
    return "%" if name in ("", "/") else name.replace("/", "%")


@dataclass(frozen=True)
class QosProfile:
    """The QoS odos offers or requests (KEEP_LAST, infinite deadline / lifespan, automatic
    liveliness: rmw_zenoh's defaults for the rest)."""

    reliable: bool = True
    transient_local: bool = False
    depth: int = 10

    def token(self) -> str:
        """rmw_zenoh's QoS string: every field equal to its default (RELIABLE, VOLATILE,
        KEEP_LAST, depth 42, infinite durations, AUTOMATIC) is left empty."""
        reliability = "" if self.reliable else "2"
        durability = "1" if self.transient_local else ""
        depth = "" if self.depth == 42 else str(self.depth)
        return f"{reliability}:{durability}:,{depth}:,:,:,,"


#: The profiles odos uses (ROS 2's defaults for each kind of topic).
RELIABLE_10 = QosProfile()
TRANSIENT_LOCAL_1 = QosProfile(transient_local=True, depth=1)  # /tf_static, as tf2 latches it
SENSOR_DATA = QosProfile(reliable=False, depth=5)  # what micro-ROS wheel encoders offer


def qos_of_topic(name: str) -> QosProfile:
    """The QoS a topic of odos is offered with: transient local for tf_static (latched, as tf2
    expects), reliable depth 10 for the rest."""
    return TRANSIENT_LOCAL_1 if name.rstrip("/").rsplit("/", 1)[-1] == "tf_static" else RELIABLE_10


def node_token(domain_id: int, zid: str, node_id: int, namespace: str, node_name: str) -> str:
    """The liveliness token that makes a node appear in ``ros2 node list``."""
    return (
        f"@ros2_lv/{domain_id}/{zid}/{node_id}/{node_id}/NN/%/{mangle(namespace)}/"
        f"{mangle(node_name)}"
    )


def endpoint_token(
    domain_id: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: str,
    namespace: str,
    node_name: str,
    topic: str,
    ros_type: str,
    qos: QosProfile,
) -> str:
    """A publisher (``MP``) or subscriber (``MS``) token: ``ros2 topic list / info -v``."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"kind: {kind!r} is not MP or MS")
    return (
        f"@ros2_lv/{domain_id}/{zid}/{node_id}/{entity_id}/{kind}/%/{mangle(namespace)}/"
        f"{mangle(node_name)}/{mangle(topic)}/{dds_type_name(ros_type)}/"
        f"{TYPE_HASHES[ros_type]}/{qos.token()}"
    )


def gid_of(token: str) -> bytes:
    """An entity's GID: XXH3-128 of its liveliness token, 16 bytes little endian."""
    import xxhash

    return xxhash.xxh3_128_intdigest(token.encode()).to_bytes(16, "little")


def join_name(namespace: str, name: str) -> str:
    """A fully qualified ROS name: a relative ``name`` under ``namespace``."""
    if name.startswith("/"):
        return name
    return (namespace.rstrip("/") + "/" + name) if namespace != "/" else "/" + name
