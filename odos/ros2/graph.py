"""Reading the ROS 2 graph off Zenoh keys, as pure functions (no Zenoh import): what a data key
or a liveliness token says about a topic's ROS name, type and QoS.

- rmw_zenoh's data key ``<domain>/<name>/<pkg>::msg::dds_::<Type>_/<RIHS01 hash>`` carries the
  name and the type; its tokens ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/MP|MS/<enclave>/<ns>/
  <node>/<topic>/<dds type>/<hash>/<qos>`` add the QoS (ros2/rmw_zenoh liveliness_utils.cpp).
- zenoh-bridge-ros2dds keys carry neither; its tokens ``@ros2_lv/<zid>/MP|MS/<key>/<type>/
  <qos>`` (``/`` written ``§``, qos ``<K>:<rel>:<dur>:<hist>,<depth>``) name both
  (zenoh-plugin-ros2dds liveliness_mgt.rs).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .wire import QosProfile

LIVELINESS_PREFIX = "@ros2_lv"
_DDS_TYPE = re.compile(r"^([A-Za-z0-9_]+)::(msg|srv|action)::dds_::([A-Za-z0-9_]+)_$")
_HASH = re.compile(r"^RIHS01_[0-9a-f]{64}$")


@dataclass(frozen=True)
class RosKey:
    """What an rmw_zenoh data key says: the domain, the ROS name and the type."""

    domain_id: int
    name: str  # /puzzlebot/odom
    ros_type: str  # nav_msgs/msg/Odometry


@dataclass(frozen=True)
class GraphEndpoint:
    """One publisher (``MP``) or subscriber (``MS``) a liveliness token declares."""

    kind: str  # MP or MS
    fmt: str  # rmw_zenoh or bridge
    name: str  # the ROS name, /puzzlebot/odom
    key: str  # the Zenoh key its samples travel on
    ros_type: str
    qos: QosProfile
    node: str = ""  # /ns/node_name (rmw_zenoh); the bridge names none


def ros_type_of_dds(dds_type: str) -> str | None:
    """``nav_msgs::msg::dds_::Odometry_`` -> ``nav_msgs/msg/Odometry`` (None if not one)."""
    m = _DDS_TYPE.match(dds_type)
    return f"{m[1]}/{m[2]}/{m[3]}" if m else None


def parse_rmw_key(key: str) -> RosKey | None:
    """The ROS name and type of an rmw_zenoh data key; None for any other key."""
    parts = key.split("/")
    if len(parts) < 4 or not parts[0].isdigit() or not _HASH.match(parts[-1]):
        return None
    ros_type = ros_type_of_dds(parts[-2])
    if ros_type is None:
        return None
    return RosKey(int(parts[0]), "/" + "/".join(parts[1:-2]), ros_type)


def ros_name(key: str) -> str:
    """The ROS topic name of a key: rmw_zenoh's name, else the key with a leading '/' (the
    bridge's mapping, and how odos's own keys appear in bags and Foxglove)."""
    parsed = parse_rmw_key(key)
    return parsed.name if parsed else "/" + key


def _unmangle(text: str) -> str:
    return "/" if text == "%" else text.replace("%", "/")


def _rmw_qos(text: str) -> QosProfile:
    """rmw_zenoh's ``<rel>:<dur>:<hist>,<depth>:...`` (an empty field is the default)."""
    fields = text.split(":")
    reliability, durability = fields[0], fields[1] if len(fields) > 1 else ""
    depth = fields[2].split(",")[1] if len(fields) > 2 and "," in fields[2] else ""
    return QosProfile(
        reliable=reliability != "2",
        transient_local=durability == "1",
        depth=int(depth) if depth.isdigit() else 42,
    )


def _bridge_qos(text: str) -> QosProfile:
    """The bridge's ``<K>:<rel>:<dur>:<hist>,<depth>``: DDS kinds (reliability 0 best effort,
    1 reliable; durability 1 transient local); empty is DDS's default (reliable for a
    writer, volatile, keep last 1)."""
    fields = (text.split(":") + ["", "", "", ""])[:4]
    depth = fields[3].split(",")[1] if "," in fields[3] else ""
    return QosProfile(
        reliable=fields[1] != "0",
        transient_local=fields[2] == "1",
        depth=int(depth) if depth.lstrip("-").isdigit() else 1,
    )


def parse_token(token: str) -> GraphEndpoint | None:
    """A publisher or subscriber token of either format; None for anything else (nodes,
    services, other programs' tokens)."""
    parts = token.split("/")
    if not parts or parts[0] != LIVELINESS_PREFIX:
        return None
    try:
        if len(parts) >= 6 and parts[2] in ("MP", "MS"):  # the bridge: no domain, no node
            name = "/" + parts[3].replace("§", "/").strip("/")
            return GraphEndpoint(
                parts[2],
                "bridge",
                name,
                parts[3].replace("§", "/"),
                parts[4].replace("§", "/"),
                _bridge_qos(parts[5]),
            )
        if len(parts) >= 13 and parts[5] in ("MP", "MS"):
            ros_type = ros_type_of_dds(parts[10])
            if ros_type is None:
                return None
            name = _unmangle(parts[9])
            namespace, node = _unmangle(parts[7]), _unmangle(parts[8])
            return GraphEndpoint(
                parts[5],
                "rmw_zenoh",
                name,
                f"{parts[1]}/{name.strip('/')}/{parts[10]}/{parts[11]}",
                ros_type,
                _rmw_qos(parts[12]),
                node=(namespace.rstrip("/") + "/" + node),
            )
    except (IndexError, ValueError):
        return None
    return None


def describe_qos(qos: QosProfile) -> str:
    """ros2 topic info -v's words for a QoS."""
    return (
        f"Reliability: {'RELIABLE' if qos.reliable else 'BEST_EFFORT'}  History (Depth): "
        f"KEEP_LAST ({qos.depth})  Durability: "
        f"{'TRANSIENT_LOCAL' if qos.transient_local else 'VOLATILE'}"
    )
