"""Encoding and decoding of messages on the wire.

Payloads are MessagePack maps. The Zenoh encoding is ``application/msgpack;<ros type>`` so a
subscriber (and ``odos topic echo``) knows the type without a schema registry.
"""

from __future__ import annotations

import re
from typing import Any, Generic, TypeVar

import msgspec

from .messages import MESSAGE_TYPES, _Msg

M = TypeVar("M", bound=_Msg)
ENCODING_PREFIX = "application/msgpack;"
_PATH_RE = re.compile(r"at `\$(.*)`$")
#: The largest payload any odos message needs (a JointState of 64 joints is ~3 kB, the static
#: TF tree ~2 kB); anything bigger is refused before it is parsed.
MAX_PAYLOAD_BYTES = 65_536
#: An offending value is shown at most this long in an error (a 10 MB string stays out of logs).
MAX_VALUE_CHARS = 80


def shorten(value: Any, limit: int = MAX_VALUE_CHARS) -> str:
    """repr(value), cut to ``limit`` characters with the length said."""
    text = repr(value)
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} chars)"


class DecodeError(ValueError):
    """A payload that is not a valid message of the expected type.

    The message names the field path and the offending value when the payload was MessagePack.
    """

    def __init__(self, type_name: str, reason: str, field: str = "", value: Any = None):
        self.type_name = type_name
        self.reason = reason
        self.field = field
        self.value = value
        where = f" field {field!r} = {shorten(value)}" if field else ""
        super().__init__(f"{type_name}:{where} {reason}".strip())


def encoding_for(msg_type: type[_Msg]) -> str:
    return ENCODING_PREFIX + msg_type.ros_type


def type_from_encoding(encoding: str) -> type[_Msg] | None:
    """The message class an encoding string names, or None."""
    if not encoding.startswith(ENCODING_PREFIX):
        return None
    return MESSAGE_TYPES.get(encoding[len(ENCODING_PREFIX) :])


def _value_at(raw: Any, path: str) -> Any:
    """Follow a msgspec error path such as ``.pose.pose.position.x`` or ``.cov[3]`` in raw data."""
    for part in re.findall(r"\.([^.\[]+)|\[(\d+)\]", path):
        name, index = part
        try:
            raw = raw[name] if name else raw[int(index)]
        except (KeyError, IndexError, TypeError):
            return None
    return raw


class Codec(Generic[M]):
    """Encoder and decoder for one message type.

    Reusable: msgspec encoders are not free to make.
    """

    def __init__(self, msg_type: type[M]):
        self.msg_type = msg_type
        self.encoding = encoding_for(msg_type)
        self._encoder = msgspec.msgpack.Encoder()
        self._decoder = msgspec.msgpack.Decoder(msg_type)

    def encode(self, msg: M) -> bytes:
        return self._encoder.encode(msg)

    def try_decode(self, payload: bytes) -> M | None:
        """The message, or None when ``payload`` is not one: the same checks as decode, with
        no reason built (a flood of garbage is refused at msgspec's cost; decode says why)."""
        if len(payload) > MAX_PAYLOAD_BYTES:
            return None
        try:
            return self._decoder.decode(payload)
        except (msgspec.ValidationError, msgspec.DecodeError, RecursionError):
            return None

    def decode(self, payload: bytes) -> M:
        if len(payload) > MAX_PAYLOAD_BYTES:
            raise DecodeError(
                self.msg_type.ros_type,
                f"payload of {len(payload)} bytes is over the {MAX_PAYLOAD_BYTES}-byte limit",
            )
        try:
            return self._decoder.decode(payload)
        except msgspec.ValidationError as exc:
            text = str(exc)
            m = _PATH_RE.search(text)
            field = m.group(1).lstrip(".") if m else ""
            reason = _PATH_RE.sub("", text).rstrip(" -") if m else text
            try:
                raw = msgspec.msgpack.decode(payload)
                value = _value_at(raw, m.group(1)) if m else None
            except (msgspec.DecodeError, RecursionError):
                value = None
            if (
                isinstance(value, float)
                and value != value
                or value in (float("inf"), float("-inf"))
            ):
                reason = "is not a finite number"
            raise DecodeError(self.msg_type.ros_type, reason, field, value) from None
        except msgspec.DecodeError as exc:
            raise DecodeError(
                self.msg_type.ros_type, f"undecodable payload ({shorten(str(exc), 120)})"
            ) from None
        except RecursionError:  # deeply nested MessagePack: refused like any other garbage
            raise DecodeError(
                self.msg_type.ros_type, "undecodable payload (nested too deeply)"
            ) from None


def encode(msg: _Msg) -> bytes:
    """Encode any message (a convenience for tools; services keep a Codec per type)."""
    return msgspec.msgpack.encode(msg)


def to_builtins(msg: _Msg) -> Any:
    """Plain dicts and lists with the ROS field names, for printing and plotting."""
    return msgspec.to_builtins(msg)
