"""ROS 2 CDR for odos's messages, through rosbags' typestore (the same codec for bags and for
the wire). Plain dicts with ROS field names <-> rosbags messages <-> CDR bytes (XCDR1 with the
4-byte encapsulation header; little endian out, either endianness in).

odos_msgs/msg/WheelEncoders has no ROS counterpart; its definition is registered here (and stored
in bags), absent readings written as NaN (and has_ticks false).
"""

from __future__ import annotations

import math
from dataclasses import fields, is_dataclass

import msgspec
import numpy as np

from schemas.messages import Float32, _Msg

from .cdr_fixed import ENCODERS, decode_float32


class CdrError(ValueError):
    """Bytes that are not a CDR sample of the expected type; the message says what is wrong."""


WHEEL_ENCODERS_MSG = """std_msgs/Header header
float64 right_angle
float64 left_angle
float64 right_speed
float64 left_speed
bool has_ticks
int64 right_ticks
int64 left_ticks
"""
WHEEL_ENCODERS = "odos_msgs/msg/WheelEncoders"


_TYPESTORE = None


def typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        store = get_typestore(Stores.ROS2_HUMBLE)
        store.register(get_types_from_msg(WHEEL_ENCODERS_MSG, WHEEL_ENCODERS))
        _TYPESTORE = store
    return _TYPESTORE


def _wheels_to_ros(data: dict) -> dict:
    out = dict(data)
    for k in ("right_angle", "left_angle", "right_speed", "left_speed"):
        out[k] = math.nan if out.get(k) is None else out[k]
    has = out.get("right_ticks") is not None and out.get("left_ticks") is not None
    out["has_ticks"] = has
    out["right_ticks"] = out.get("right_ticks") or 0 if has else 0
    out["left_ticks"] = out.get("left_ticks") or 0 if has else 0
    return out


def _wheels_from_ros(data: dict) -> dict:
    out = dict(data)
    for k in ("right_angle", "left_angle", "right_speed", "left_speed"):
        if isinstance(out[k], float) and math.isnan(out[k]):
            out[k] = None
    if not out.pop("has_ticks"):
        out["right_ticks"] = out["left_ticks"] = None
    return out


def to_ros(typename: str, data: dict):
    """A plain dict with ROS field names -> a rosbags message of ``typename``."""
    if typename == WHEEL_ENCODERS:
        data = _wheels_to_ros(data)
    return _builder(typename)(data)


_BUILDERS: dict = {}


def _builder(typename: str):
    """A function dict -> rosbags message of ``typename``, made once per type from the
    typestore's field definitions (the hot path: every odom and tf on the ROS 2 wire)."""
    built = _BUILDERS.get(typename)
    if built is not None:
        return built
    from rosbags.typesys.base import Nodetype

    store = typestore()
    cls = store.types[typename]
    _, fdefs = store.fielddefs[typename]
    fields_ = []
    for name, (kind, spec) in fdefs:
        if kind == Nodetype.NAME:
            sub = _builder(spec)
            fields_.append((name, lambda v, sub=sub: sub(v or {})))
        elif kind == Nodetype.BASE:
            default = "" if spec[0] == "string" else 0
            fields_.append((name, lambda v, d=default: d if v is None else v))
        else:  # ARRAY (fixed length) or SEQUENCE
            (sub_kind, sub_spec), length = spec
            if sub_kind == Nodetype.BASE and sub_spec[0] != "string":
                dtype = bool if sub_spec[0] == "bool" else sub_spec[0]
                # a fixed-length array left out is zeros of its length (CDR has no "absent")
                empty = length if kind == Nodetype.ARRAY else 0
                fields_.append(
                    (
                        name,
                        lambda v, t=dtype, n=empty: (
                            np.asarray(v, dtype=t) if v else np.zeros(n, dtype=t)
                        ),
                    )
                )
            elif sub_kind == Nodetype.BASE:
                fields_.append((name, lambda v: list(v or [])))
            else:
                sub = _builder(sub_spec)
                fields_.append((name, lambda v, sub=sub: [sub(x) for x in v or []]))

    def build(data: dict):
        return cls(**{name: convert(data.get(name)) for name, convert in fields_})

    _BUILDERS[typename] = build
    return build


def from_ros(msg) -> dict:
    """A rosbags (or any dataclass) message -> plain dict with ROS field names."""
    out = {}
    for f in fields(msg):
        if f.name == "__msgtype__":
            continue
        v = getattr(msg, f.name)
        if is_dataclass(v):
            out[f.name] = from_ros(v)
        elif isinstance(v, np.ndarray):
            out[f.name] = v.tolist()
        elif isinstance(v, list):
            out[f.name] = [from_ros(x) if is_dataclass(x) else x for x in v]
        else:
            out[f.name] = v
    if getattr(msg, "__msgtype__", "") == WHEEL_ENCODERS:
        out = _wheels_from_ros(out)
    return out


def encode(msg: _Msg) -> bytes:
    """A schemas Struct -> CDR bytes of its ROS type (the hot types by their fixed layout)."""
    fixed = ENCODERS.get(msg.ros_type)
    if fixed is not None:
        return fixed(msg)
    return encode_generic(msg)


def encode_generic(msg: _Msg) -> bytes:
    """Through rosbags' serializer, for any type."""
    store = typestore()
    return bytes(store.serialize_cdr(to_ros(msg.ros_type, msgspec.to_builtins(msg)), msg.ros_type))


def decode(payload: bytes, msg_type: type[_Msg]) -> _Msg:
    """CDR bytes -> a validated schemas Struct (NaN and inf refused like on the native keys,
    except in types whose fields allow them)."""
    if msg_type is Float32:  # every wheel sample of the robot: its plain case checked here
        value = decode_float32(payload)
        if value is not None:
            return Float32(data=value)
    if len(payload) < 4 or payload[0] != 0 or payload[1] not in (0, 1) or payload[2:4] != b"\0\0":
        raise CdrError(
            f"CDR header: {payload[:4].hex() or 'empty'}, expected 00 01 00 00 "
            f"(little endian) or 00 00 00 00 ({msg_type.ros_type})"
        )
    try:
        raw = typestore().deserialize_cdr(payload, msg_type.ros_type)
    except Exception as exc:  # rosbags raises struct.error, IndexError, ... on short input
        raise CdrError(
            f"not a {msg_type.ros_type} in CDR ({len(payload)} bytes: {type(exc).__name__})"
        ) from None
    try:
        return msgspec.convert(from_ros(raw), msg_type)
    except msgspec.ValidationError as exc:
        raise CdrError(f"{msg_type.ros_type}: {exc}") from None


def decode_data(payload: bytes, ros_type: str) -> dict:
    """CDR bytes of any type rosbags knows (ROS 2 Humble's, and odos's own) -> a plain dict with
    ROS field names, unvalidated: what a tool shows of another program's sample."""
    store = typestore()
    if ros_type not in store.types:
        raise CdrError(f"{ros_type}: no ROS 2 definition of this type")
    if len(payload) < 4 or payload[0] != 0 or payload[1] not in (0, 1):
        raise CdrError(f"CDR header: {payload[:4].hex() or 'empty'}, not CDR ({ros_type})")
    try:
        return from_ros(store.deserialize_cdr(payload, ros_type))
    except Exception as exc:  # rosbags raises struct.error, IndexError, ... on short input
        raise CdrError(
            f"not a {ros_type} in CDR ({len(payload)} bytes: {type(exc).__name__})"
        ) from None


def encode_data(data: dict, ros_type: str) -> bytes:
    """A plain dict with ROS field names -> CDR bytes of ``ros_type`` (little endian)."""
    store = typestore()
    if ros_type not in store.types:
        raise CdrError(f"{ros_type}: no ROS 2 definition of this type")
    return bytes(store.serialize_cdr(to_ros(ros_type, data), ros_type))
