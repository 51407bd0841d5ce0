"""rosbag2 bags in MCAP with ROS 2 CDR payloads, through rosbags: what ros2 bag, Foxglove and evo
open. Topics are the Zenoh keys with a leading '/' (puzzlebot/odom -> /puzzlebot/odom).

odos_msgs/msg/WheelEncoders has no ROS counterpart; its definition is registered here and stored
in the bag, absent readings written as NaN (and has_ticks false).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import fields, is_dataclass
from pathlib import Path

import numpy as np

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


class BagError(ValueError):
    """A bag that cannot be read or written; the message names the file."""


_TYPESTORE = None


def typestore():
    global _TYPESTORE
    if _TYPESTORE is None:
        from rosbags.typesys import Stores, get_typestore, get_types_from_msg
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
    store = typestore()
    if typename == WHEEL_ENCODERS:
        data = _wheels_to_ros(data)
    return _build(store, typename, data)


def _build(store, typename: str, data: dict):
    from rosbags.typesys.base import Nodetype
    cls = store.types[typename]
    _, fdefs = store.fielddefs[typename]
    kwargs = {}
    for name, (kind, spec) in fdefs:
        value = data.get(name)
        if kind == Nodetype.NAME:
            kwargs[name] = _build(store, spec, value or {})
        elif kind == Nodetype.BASE:
            kwargs[name] = value if value is not None else (0 if spec[0] != "string" else "")
        else:  # ARRAY or SEQUENCE
            (sub_kind, sub_spec), _ = spec
            items = value or []
            if sub_kind == Nodetype.BASE and sub_spec[0] != "string":
                kwargs[name] = np.asarray(items, dtype=bool if sub_spec[0] == "bool" else sub_spec[0])
            elif sub_kind == Nodetype.BASE:
                kwargs[name] = list(items)
            else:
                kwargs[name] = [_build(store, sub_spec, v) for v in items]
    return cls(**kwargs)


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


class BagWriter:
    """Write messages (plain dicts) into a new rosbag2 MCAP bag folder."""

    def __init__(self, path: str | Path):
        from rosbags.rosbag2 import StoragePlugin, Writer
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path}: already exists (rosbag2 writes a new folder)")
        self._writer = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()
        self._connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}

    def write(self, key: str, typename: str, stamp_ns: int, data: dict) -> None:
        store = typestore()
        if typename not in store.types:
            raise BagError(f"{key}: type {typename!r} has no ROS 2 definition")
        conn = self._connections.get(key)
        if conn is None:
            conn = self._connections[key] = self._writer.add_connection(
                "/" + key, typename, typestore=store)
        payload = store.serialize_cdr(to_ros(typename, data), typename)
        self._writer.write(conn, stamp_ns, payload)
        self.counts[key] = self.counts.get(key, 0) + 1

    def close(self) -> None:
        self._writer.close()


def read_bag(path: str | Path) -> Iterator[tuple[str, str, int, dict]]:
    """(key, ROS type, log time ns, plain dict) for every message, in time order."""
    from rosbags.highlevel import AnyReader
    path = Path(path)
    if not path.exists():
        raise BagError(f"{path}: no such bag")
    store = typestore()
    with AnyReader([path], default_typestore=store) as reader:
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            yield conn.topic.lstrip("/"), conn.msgtype, t_ns, from_ros(msg)


__all__ = ["BagError", "BagWriter", "WHEEL_ENCODERS", "from_ros", "read_bag", "to_ros",
           "typestore"]
