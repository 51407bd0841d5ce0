"""Fixed-layout CDR for the hot types: nav_msgs/Odometry, tf2_msgs/TFMessage and
sensor_msgs/JointState out, std_msgs/Float32 in, written with struct from the types' known
layouts (XCDR1, little endian, the 4-byte encapsulation header; alignment counted from after
the header, as rosbags and Fast DDS do). Every odom, tf and joint state on the ROS 2 wire goes
through here; through rosbags' generic serializer one Odometry cost 24-48 us, here a few.
Checked against rosbags' decoder (an independent implementation) in the unit tests; every
other type, and any input that is not the plain little-endian case, takes rosbags."""

from __future__ import annotations

import struct

HEADER_LE = b"\x00\x01\x00\x00"
_F32_LE = struct.Struct("<f")
_F32_BE = struct.Struct(">f")
_STAMP = struct.Struct("<iI")
_U32 = struct.Struct("<I")


class _Writer:
    __slots__ = ("parts", "size")

    def __init__(self):
        self.parts: list[bytes] = [HEADER_LE]
        self.size = 0  # bytes after the encapsulation header

    def pad(self, align: int) -> None:
        gap = -self.size % align
        if gap:
            self.parts.append(b"\0" * gap)
            self.size += gap

    def raw(self, data: bytes) -> None:
        self.parts.append(data)
        self.size += len(data)

    def stamp(self, sec: int, nanosec: int) -> None:
        self.pad(4)
        self.raw(_STAMP.pack(sec, nanosec))

    def string(self, text: str) -> None:
        data = text.encode()
        self.pad(4)
        self.raw(_U32.pack(len(data) + 1))
        self.raw(data + b"\0")

    def doubles(self, values) -> None:
        self.pad(8)
        self.raw(struct.pack(f"<{len(values)}d", *values))

    def double_sequence(self, values) -> None:
        self.pad(4)
        self.raw(_U32.pack(len(values)))
        if values:
            self.doubles(values)

    def bytes(self) -> bytes:
        return b"".join(self.parts)


def _header(w: _Writer, header) -> None:
    w.stamp(header.stamp.sec, header.stamp.nanosec)
    w.string(header.frame_id)


_ODOMETRY_DOUBLES = struct.Struct("<85d")  # pose 7, its covariance 36, twist 6, its covariance 36
_FRAMES_BLOCKS: dict[tuple[str, str], bytes] = {}  # a robot's odom frames do not change


def _odometry_frames(frame_id: str, child_frame_id: str) -> bytes:
    """The bytes between the stamp and the first double: both strings and the padding, which
    depend on the two frame ids alone (the stamp ends at offset 8, the doubles start 8-aligned)."""
    key = (frame_id, child_frame_id)
    block = _FRAMES_BLOCKS.get(key)
    if block is None:
        w = _Writer()
        w.parts, w.size = [], 8
        w.string(frame_id)
        w.string(child_frame_id)
        w.pad(8)
        block = w.bytes()
        if len(_FRAMES_BLOCKS) < 64:
            _FRAMES_BLOCKS[key] = block
    return block


def encode_odometry(msg) -> bytes:
    """Every odom on the ROS 2 wire: one pack of its 85 doubles after the stamp and frames."""
    header = msg.header
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    lin, ang = msg.twist.twist.linear, msg.twist.twist.angular
    return (
        HEADER_LE
        + _STAMP.pack(header.stamp.sec, header.stamp.nanosec)
        + _odometry_frames(header.frame_id, msg.child_frame_id)
        + _ODOMETRY_DOUBLES.pack(
            p.x,
            p.y,
            p.z,
            q.x,
            q.y,
            q.z,
            q.w,
            *msg.pose.covariance,
            lin.x,
            lin.y,
            lin.z,
            ang.x,
            ang.y,
            ang.z,
            *msg.twist.covariance,
        )
    )


def encode_tf_message(msg) -> bytes:
    w = _Writer()
    w.raw(_U32.pack(len(msg.transforms)))
    for ts in msg.transforms:
        _header(w, ts.header)
        w.string(ts.child_frame_id)
        tr, rot = ts.transform.translation, ts.transform.rotation
        w.doubles((tr.x, tr.y, tr.z, rot.x, rot.y, rot.z, rot.w))
    return w.bytes()


def encode_joint_state(msg) -> bytes:
    w = _Writer()
    _header(w, msg.header)
    w.pad(4)
    w.raw(_U32.pack(len(msg.name)))
    for name in msg.name:
        w.string(name)
    for values in (msg.position, msg.velocity, msg.effort):
        w.double_sequence(values)
    return w.bytes()


ENCODERS = {
    "nav_msgs/msg/Odometry": encode_odometry,
    "tf2_msgs/msg/TFMessage": encode_tf_message,
    "sensor_msgs/msg/JointState": encode_joint_state,
}


def decode_float32(payload: bytes) -> float | None:
    """std_msgs/Float32's value, or None when the payload is not the plain 8-byte case (then
    the generic decoder says what is wrong with it)."""
    if len(payload) != 8 or payload[0] != 0 or payload[2:4] != b"\0\0":
        return None
    if payload[1] == 1:
        return _F32_LE.unpack_from(payload, 4)[0]
    if payload[1] == 0:
        return _F32_BE.unpack_from(payload, 4)[0]
    return None
