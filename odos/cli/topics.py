"""How the tools see topics: a key as the user types it (ROS spells it ``/puzzlebot/odom``), the
graph (odos's services' endpoints and the ROS 2 liveliness tokens of rmw_zenoh nodes and
zenoh-bridge-ros2dds), and one decoding of a sample whatever format it came in: odos's
MessagePack (named by its encoding), or CDR of the type its rmw_zenoh key or the graph names."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field

import msgspec
import zenoh

from schemas import type_from_encoding

from ..ros2 import QosProfile, domain_id, qos_of_topic
from ..ros2.cdr import CdrError, decode_data
from ..ros2.graph import LIVELINESS_PREFIX, parse_rmw_key, parse_token, ros_name
from .common import CliError, collect_nodes

KEY_HELP = (
    "type a ROS name such as /puzzlebot/odom or a Zenoh key expression such as "
    "puzzlebot/odom, 'puzzlebot/*', 'puzzlebot/joint_*' or 'puzzlebot/**' (chunks "
    "between single '/', no spaces, '#' or '?')"
)


def user_key(text: str, what: str = "key") -> str:
    """A key as the user typed it -> a Zenoh key expression: ROS's leading '/' (and a trailing
    one) dropped; anything Zenoh would refuse is one line saying what to type."""
    key = "/".join(_glob_chunk(c) for c in text.strip().strip("/").split("/"))
    if not key or any(c in key for c in " #?"):
        raise CliError(f"{what} {text!r}: not a key; {KEY_HELP}")
    try:
        zenoh.KeyExpr(key)
    except Exception:  # zenoh.ZError carries a Rust source path: say what to type instead
        raise CliError(f"{what} {text!r}: not a key; {KEY_HELP}") from None
    return key


def _glob_chunk(chunk: str) -> str:
    """``joint_*`` as a shell glob: Zenoh spells a wildcard inside a chunk ``joint_$*``."""
    if chunk in ("*", "**") or "*" not in chunk or "$*" in chunk:
        return chunk
    return chunk.replace("*", "$*")


def rmw_form(key: str, domain: int) -> str | None:
    """The rmw_zenoh data keys of the ROS names ``key`` covers (any type), unless ``key``
    already covers them or is one already."""
    if parse_rmw_key(key) is not None or key.startswith(("@", "odos/")):
        return None
    rmw = zenoh.KeyExpr.autocanonize(f"{domain}/{key}/*/*")
    return None if zenoh.KeyExpr(key).includes(rmw) else str(rmw)


def ros_domain(loaded) -> int:
    """The ROS domain of rmw_zenoh keys (ros2.domain_id, or ROS_DOMAIN_ID)."""
    return domain_id(loaded.settings.ros2)  # a bad ROS_DOMAIN_ID is a ConfigError


def subscription_keys(key: str, domain: int) -> list[str]:
    """What to subscribe to for a user's key: itself, and its rmw_zenoh form."""
    return [key] + [k for k in (rmw_form(key, domain),) if k]


@dataclass
class Topic:
    """One key of the graph: its ROS name, type, wire format, QoS and who uses it."""

    key: str
    ros_type: str = ""
    fmt: str = "odos"  # odos (MessagePack), rmw_zenoh or bridge (CDR)
    qos: QosProfile | None = None
    request: str = ""  # a queryable's request type (set_pose's SetPose)
    roles: dict[str, set] = field(default_factory=lambda: defaultdict(set))  # role -> nodes

    @property
    def name(self) -> str:
        return ros_name(self.key)


class Graph:
    """Who publishes, subscribes to and serves which key, with types and QoS: odos's services
    answer with their endpoints, ROS 2 nodes and bridges with liveliness tokens."""

    ROLE_OF_TOKEN = {"MP": "publishes", "MS": "subscribes"}

    def __init__(self, session: zenoh.Session, timeout: float = 1.0):
        self.topics: dict[str, Topic] = {}
        for info in collect_nodes(session, timeout):
            for role, entries in info.endpoints.items():
                for key, ros_type in entries.items():
                    topic = self._topic(key)
                    if role == "requests":
                        topic.request = ros_type
                        continue
                    topic.ros_type = topic.ros_type or ros_type
                    topic.roles[role].add(info.service)
        try:
            replies = list(session.liveliness().get(f"{LIVELINESS_PREFIX}/**", timeout=timeout))
        except Exception:  # an ACL that refuses the query: the tokens stay unknown
            replies = []
        for reply in replies:
            if reply.ok is None:
                continue
            ep = parse_token(str(reply.ok.key_expr))
            if ep is None:
                continue
            topic = self._topic(ep.key)
            topic.ros_type = topic.ros_type or ep.ros_type
            topic.fmt, topic.qos = ep.fmt, ep.qos
            topic.roles[self.ROLE_OF_TOKEN[ep.kind]].add(ep.node or "(bridge)")

    def _topic(self, key: str) -> Topic:
        topic = self.topics.get(key)
        if topic is None:
            parsed = parse_rmw_key(key)
            topic = self.topics[key] = Topic(
                key, parsed.ros_type if parsed else "", "rmw_zenoh" if parsed else "odos"
            )
        return topic

    def type_of(self, key: str) -> str:
        parsed = parse_rmw_key(key)
        if parsed is not None:
            return parsed.ros_type
        topic = self.topics.get(key)
        return topic.ros_type if topic else ""

    def matching(self, key_expr: str) -> list[Topic]:
        """The topics a user's key covers: by their key, or (rmw_zenoh) by their ROS name."""
        ke = zenoh.KeyExpr(key_expr)
        out = []
        for topic in self.topics.values():
            name = topic.name.strip("/")
            if ke.intersects(zenoh.KeyExpr(topic.key)) or (
                topic.fmt == "rmw_zenoh" and name and ke.intersects(zenoh.KeyExpr(name))
            ):
                out.append(topic)
        return sorted(out, key=lambda t: (t.name, t.fmt))

    def qos_of(self, topic: Topic) -> QosProfile:
        return topic.qos or qos_of_topic(topic.key)


@dataclass
class Decoded:
    key: str
    name: str  # the ROS name
    ros_type: str
    fmt: str
    data: object  # plain data with ROS field names, or bytes when it cannot be decoded


def decode_sample(sample, graph: Graph | None = None) -> Decoded:
    """One sample, whatever its format: odos's MessagePack by its encoding; CDR by the type its
    rmw_zenoh key or the graph gives; else MessagePack of no known type, else the bytes."""
    key = str(sample.key_expr)
    raw = sample.payload.to_bytes()
    encoding = str(sample.encoding)
    msg_type = type_from_encoding(encoding)
    name = ros_name(key)
    if msg_type is not None:
        try:
            return Decoded(key, name, msg_type.ros_type, "odos", msgspec.msgpack.decode(raw))
        except msgspec.DecodeError:
            return Decoded(key, name, msg_type.ros_type, "odos", raw)
    parsed = parse_rmw_key(key)
    ros_type = parsed.ros_type if parsed else (graph.type_of(key) if graph else "")
    if ros_type:
        fmt = "rmw_zenoh" if parsed else "bridge"
        try:
            return Decoded(key, name, ros_type, fmt, decode_data(raw, ros_type))
        except CdrError:
            return Decoded(key, name, ros_type, fmt, raw)
    try:
        return Decoded(key, name, encoding or "msgpack", "odos", msgspec.msgpack.decode(raw))
    except msgspec.DecodeError:
        return Decoded(key, name, encoding or "bytes", "odos", raw)


class OneFormatPerName:
    """odos with ``--ros2 rmw_zenoh`` sends /puzzlebot/odom twice (MessagePack and CDR); a tool
    shows a ROS name in the first format it saw it in, never both."""

    def __init__(self):
        self.format_of: dict[str, str] = {}

    def accept(self, name: str, fmt: str) -> bool:
        return self.format_of.setdefault(name, fmt) == fmt
