"""The time series that ``odos plot`` and ``odos view``'s page both draw, defined once: which key
and field each default series reads, its unit and label, the field-path syntax of
``odos topic echo --field`` (``pose.pose.position.x``, ``velocity[0]``) and rqt_plot's
``KEY:FIELD`` (``puzzlebot/odom:twist.twist.linear.x``), and the unwrapped heading.

A quaternion (anything with x, y, z, w) also has the derived field ``yaw`` (rad), so
``puzzlebot/odom:pose.pose.orientation.yaw`` plots the heading. Pure: no middleware."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from ..errors import OdosError
from ..geometry import yaw_from_quaternion


class FieldPathError(OdosError, ValueError):
    """A field path that does not parse, or names a field the message does not have."""


_TOKEN = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)|\[(\d+)\]|(\.)")


def parse_field_path(path: str) -> tuple[str | int, ...]:
    """``pose.pose.position.x`` -> ("pose", "pose", "position", "x"); ``velocity[1]`` ->
    ("velocity", 1). Raises FieldPathError naming the path on anything else."""
    parts: list[str | int] = []
    pos, expect_name = 0, True
    path = path.strip()
    if not path:
        raise FieldPathError("field path: empty (e.g. pose.pose.position.x)")
    while pos < len(path):
        m = _TOKEN.match(path, pos)
        if m is None:
            raise FieldPathError(f"field path {path!r}: unexpected {path[pos:]!r}")
        name, index, dot = m.groups()
        if dot:
            if expect_name:
                raise FieldPathError(f"field path {path!r}: a '.' with no field before it")
            expect_name = True
        elif name is not None:
            if not expect_name:
                raise FieldPathError(f"field path {path!r}: missing '.' before {name!r}")
            parts.append(name)
            expect_name = False
        else:
            if expect_name and parts:
                raise FieldPathError(f"field path {path!r}: '[{index}]' after a '.'")
            parts.append(int(index))
            expect_name = False
        pos = m.end()
    if expect_name:
        raise FieldPathError(f"field path {path!r}: ends with '.'")
    return tuple(parts)


def _child(data, name: str):
    if isinstance(data, dict):
        if name in data:
            return data[name]
    elif hasattr(data, name) and not name.startswith("_"):
        return getattr(data, name)
    if name == "yaw":  # derived: the heading of a quaternion
        try:
            q = [float(_child(data, c)) for c in ("x", "y", "z", "w")]
        except (FieldPathError, TypeError, ValueError):
            pass
        else:
            return yaw_from_quaternion(*q)
    raise FieldPathError(f"no field {name!r}")


def field_value(data, path: str | tuple[str | int, ...]):
    """The value at ``path`` in a decoded message (plain dicts and lists, or msgspec Structs).
    Raises FieldPathError naming the missing field or index."""
    parts = parse_field_path(path) if isinstance(path, str) else path
    for part in parts:
        if isinstance(part, int):
            if not (isinstance(data, (list, tuple)) and part < len(data)):
                raise FieldPathError(f"no element [{part}]")
            data = data[part]
        else:
            data = _child(data, part)
    return data


def numeric(value) -> float | None:
    """The value as a float if it is a plottable number (bool and non-finite are not)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def parse_key_field(spec: str) -> tuple[str, str]:
    """``puzzlebot/odom:twist.twist.linear.x`` -> (key, field), the field after the colon. A
    leading '/' of the key is dropped (``/puzzlebot/odom``, as ROS spells topics)."""
    key, sep, field = spec.strip().partition(":")
    key = key.strip().strip("/")
    if not sep or not key or not field.strip():
        raise FieldPathError(
            f"{spec!r}: expected KEY:FIELD, e.g. puzzlebot/odom:twist.twist.linear.x"
        )
    if any(c in key for c in "*$?#"):
        raise FieldPathError(f"{spec!r}: a plotted key is one key, not an expression")
    parse_field_path(field)
    return key, field.strip()


class Unwrap:
    """Heading made continuous sample by sample (a turn through +-180 deg is not a 360 deg jump):
    the same rule as numpy.unwrap, applied incrementally for live streams."""

    def __init__(self) -> None:
        self.last: float | None = None
        self.offset = 0.0

    def __call__(self, theta: float) -> float:
        if self.last is not None:  # numpy.unwrap's correction, step by step
            d = theta - self.last
            wrapped = (d + math.pi) % (2 * math.pi) - math.pi
            if wrapped == -math.pi and d > 0:
                wrapped = math.pi
            if abs(d) >= math.pi:
                self.offset += wrapped - d
        self.last = theta
        return theta + self.offset


def unwrapped_degrees(theta) -> np.ndarray:
    """Heading in degrees, continuous (batch form of Unwrap)."""
    return np.degrees(np.unwrap(np.asarray(theta, dtype=float)))


@dataclass(frozen=True)
class SeriesSpec:
    """One default series: ``topic`` is the key's last part (``{ns}/<topic>``)."""

    name: str
    topic: str
    field: str
    unit: str
    group: str
    #: "deg_unwrapped": radians in, continuous degrees out (the heading)
    transform: str = ""

    @property
    def label(self) -> str:
        return f"{self.name} [{self.unit}]"

    def key(self, ns: str) -> str:
        return f"{ns}/{self.topic}"


#: What rqt_plot users look at first, in the order both odos plot and the page show them.
DEFAULT_SERIES: tuple[SeriesSpec, ...] = (
    SeriesSpec("x", "odom", "pose.pose.position.x", "m", "position"),
    SeriesSpec("y", "odom", "pose.pose.position.y", "m", "position"),
    SeriesSpec("yaw", "odom", "pose.pose.orientation.yaw", "deg", "yaw", "deg_unwrapped"),
    SeriesSpec("v", "odom", "twist.twist.linear.x", "m/s", "v"),
    SeriesSpec("w", "odom", "twist.twist.angular.z", "rad/s", "w"),
    SeriesSpec("wheel_right", "joint_states", "velocity[0]", "rad/s", "wheels"),
    SeriesSpec("wheel_left", "joint_states", "velocity[1]", "rad/s", "wheels"),
)

SERIES_BY_NAME = {s.name: s for s in DEFAULT_SERIES}
