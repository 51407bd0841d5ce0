"""Who may do what on a secured odos deployment: the identities and the router's ACL.

Default deny. Each service may publish only its own outputs, subscribe only to its inputs,
serve only its own queryables and declare liveliness tokens only under its own name; `monitor`
(the odos tools) reads everything and writes nothing; `operator` is monitor plus cmd_vel and
set_pose; `ros2` (a zenoh-bridge-ros2dds, or a ROS machine's rmw_zenohd joined to the router)
feeds the robot's ROS wheel, IMU and cmd_vel topics and reads odos's ROS outputs. Identities are
certificate common names (mutual TLS), which the router authenticates: zids and interfaces are
not authenticated (zenoh-security.md).

The rules are derived from the contract, never written key by key: every key of
``schemas.Keys`` (and every ROS topic of ``odos.ros2.ros2_topics``) must have an owner in
:data:`TOPICS` / :data:`QUERYABLES`, or :func:`grants` raises, so a new key cannot be forgotten.
Fleet-wide grants use the namespace ``*``; ``robots`` makes them per namespace, so one robot's
identity cannot drive, set_pose or feed another robot (its CN is ``<robot>/<identity>``).

The Zenoh 1.10 ACL pitfalls, each handled here: flows are seen from the router (a subscriber
needs ingress declare_subscriber *and* egress put; a publisher needs egress declare_subscriber or
Publisher.put sends nothing); a rule's key expression must *include* the key declared or asked
(a subscription on ``**`` or ``puzzlebot/*`` is refused whole, not narrowed: hence a publisher
may hear of subscriptions on any key, and a server may receive queries on any key; what it
may declare stays narrow, so it still answers only on its own queryables); queries need
ingress query + egress reply for the asker and egress query + ingress reply + ingress
declare_queryable for the server; liveliness has its own message kinds; ``@`` chunks (``@adv``,
``@ros2_lv``) are verbatim, matched by no wildcard, so they are named.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import msgspec

from schemas import INFO_ALL, SERVICE_NAMES, Keys, info_key, liveliness_key

SERVICES = SERVICE_NAMES  # each service is an identity of its own (schemas.SERVICES)
TOOLS = ("monitor", "operator")
ROS2_IDENTITY = "ros2"
IDENTITIES = (*SERVICES, *TOOLS, ROS2_IDENTITY)
#: Identities made once per robot namespace with ``--robots`` (monitor stays fleet-wide).
PER_ROBOT = (*SERVICES, "operator", ROS2_IDENTITY)

#: Each topic of schemas.Keys: (its publisher, its subscribers). monitor and operator read all.
TOPICS: dict[str, tuple[str, tuple[str, ...]]] = {
    "wheels": ("encoder_bridge", ("localisation", "joint_states")),
    "imu": ("encoder_bridge", ("localisation",)),
    "ground_truth": ("encoder_bridge", ()),
    "odom": ("localisation", ("tf_tree", "joint_states")),
    "tf": ("tf_tree", ()),
    "tf_static": ("tf_tree", ()),
    "joint_states": ("joint_states", ("tf_tree",)),
    "cmd_vel": ("operator", ("encoder_bridge",)),
}
#: Each queryable of schemas.Keys: (its server, the identities that may ask it).
QUERYABLES: dict[str, tuple[str, tuple[str, ...]]] = {
    "tf_lookup": ("tf_tree", ("monitor", "operator")),
    "tf_static": ("tf_tree", ("monitor", "operator")),
    "set_pose": ("localisation", ("operator",)),
    "set_parameters": ("encoder_bridge", ("operator",)),
}
#: Each ROS 2 topic of odos.ros2.Ros2Topics: (its publishers, its subscribers) among odos's
#: identities and ros2. cmd_vel goes both ways: a ROS teleop drives the simulator, and odos's
#: cmd_vel is offered to the robot.
ROS2_TOPICS: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "odom": (("localisation",), (ROS2_IDENTITY,)),
    "tf": (("tf_tree",), (ROS2_IDENTITY,)),
    "tf_static": (("tf_tree",), (ROS2_IDENTITY,)),
    "joint_states": (("joint_states",), (ROS2_IDENTITY,)),
    "cmd_vel": ((ROS2_IDENTITY, "encoder_bridge"), ("encoder_bridge", ROS2_IDENTITY)),
    # localisation pairs the robot's wheel speeds itself (no hop through encoder_bridge)
    "right_wheel": ((ROS2_IDENTITY,), ("encoder_bridge", "localisation")),
    "left_wheel": ((ROS2_IDENTITY,), ("encoder_bridge", "localisation")),
    "imu": ((ROS2_IDENTITY,), ("encoder_bridge",)),
}
#: Whose liveliness each service watches (the simulator waits for localisation; localisation
#: notices a restarted encoder_bridge by its new token).
#: whose liveliness a service watches beyond its own (the simulator waits for localisation).
#: Every service also watches its own name's tokens and asks its own name's info: that is how a
#: second instance finds the first and refuses to start.
WATCHES = {"encoder_bridge": ("localisation",)}
#: rmw_zenoh's graph tokens: @ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<ns>/<node>/...
ROS2_GRAPH = "@ros2_lv/**"


def _keys_of(keys_type) -> set[str]:
    """The key properties of a Keys class (its bases' too)."""
    return {n for cls in keys_type.__mro__ for n, v in vars(cls).items() if isinstance(v, property)}


def check_contract() -> None:
    """Every key of schemas.Keys and every ROS 2 topic has an owner here (else ValueError)."""
    from ..ros2.topics import Ros2Topics

    missing = _keys_of(Keys) - set(TOPICS) - set(QUERYABLES)
    ros_missing = set(Ros2Topics.__dataclass_fields__) - set(ROS2_TOPICS)
    if missing or ros_missing:
        raise ValueError(
            "odos.security: no ACL owner for "
            + ", ".join(sorted(missing) + [f"ros2.{k}" for k in sorted(ros_missing)])
            + " (add it to TOPICS, QUERYABLES or ROS2_TOPICS)"
        )


@dataclass(frozen=True)
class Grants:
    """Key expressions an identity may use, by what it does with them."""

    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    serve: tuple[str, ...] = ()  # queryables it declares and answers
    ask: tuple[str, ...] = ()  # queries it sends
    tokens: tuple[str, ...] = ()  # liveliness tokens it declares
    watch: tuple[str, ...] = ()  # liveliness it queries and subscribes to

    def __add__(self, other: Grants) -> Grants:
        return Grants(
            **{
                f: tuple(dict.fromkeys(getattr(self, f) + getattr(other, f)))
                for f in self.__dataclass_fields__
            }
        )


@dataclass
class _Builder:
    by_identity: dict[str, Grants] = field(default_factory=dict)

    def add(self, identity: str, **kinds: tuple[str, ...]) -> None:
        self.by_identity[identity] = self.by_identity.get(identity, Grants()) + Grants(**kinds)


def _advanced(key: str) -> str:
    """The zenoh-ext AdvancedPublisher's cache, heartbeat and detection keys of a topic."""
    return f"{key}/@adv/**"


def _ros2_keys(ns: str, settings) -> dict[str, list[tuple[str, bool]]]:
    """(key expression, transient local) of every ROS 2 topic of robot ``ns`` in the format of
    ``settings`` (rmw_zenoh's keys for any domain, or the bridge's)."""
    from ..ros2 import bridge_key, dds_type_name, ros2_topics
    from ..ros2.wire import TYPE_HASHES

    p = settings.ros2
    out: dict[str, list[tuple[str, bool]]] = {name: [] for name in ROS2_TOPICS}
    # ros2.format off when the certificates are made: both formats, either may be turned on
    for fmt in [p.format] if p.format != "off" else ["rmw_zenoh", "bridge"]:
        topics = ros2_topics(msgspec.structs.replace(p, format=fmt), ns)
        for name in ROS2_TOPICS:
            t = getattr(topics, name)
            if fmt == "rmw_zenoh":  # any domain
                hashed = f"{dds_type_name(t.ros_type)}/{TYPE_HASHES[t.ros_type]}"
                key = f"*/{t.name.strip('/')}/{hashed}"
            else:
                key = bridge_key(p.bridge_namespace, t.name)
            out[name].append((key, t.qos.transient_local))
    return out


def _robot_grants(b: _Builder, ns: str, prefix: str, settings) -> None:
    """The grants of one namespace (``*``: every one-chunk robot) to identities named
    ``prefix + identity``."""
    keys = Keys.matching(ns)
    who = {i: prefix + i for i in PER_ROBOT}
    for topic, (publisher, subscribers) in TOPICS.items():
        key = getattr(keys, topic)
        b.add(who[publisher], publish=(key,))
        for s in subscribers:
            b.add(who[s], subscribe=(key,))
    for name, (server, askers) in QUERYABLES.items():
        key = getattr(keys, name)
        b.add(who[server], serve=(key,))
        if "operator" in askers:
            b.add(who["operator"], ask=(key,))
    for service in SERVICES:
        b.add(
            who[service],
            serve=(info_key(ns, service, "*"),),
            ask=(info_key(ns, service, "*"),),
            tokens=(liveliness_key(ns, service, "*"),),
            watch=tuple(liveliness_key(ns, w, "*") for w in (service, *WATCHES.get(service, ()))),
        )
    if settings is None:
        return
    for topic, key, latched in (
        (topic, key, latched)
        for topic, found in _ros2_keys(ns, settings).items()
        for key, latched in found
    ):
        publishers, subscribers = ROS2_TOPICS[topic]
        for p in publishers:
            b.add(who[p], publish=(key, _advanced(key)) if latched else (key,))
            if latched:
                b.add(who[p], serve=(_advanced(key),), tokens=(_advanced(key),))
        for s in subscribers:
            b.add(who[s], subscribe=(key, _advanced(key)) if latched else (key,))
            if latched:
                b.add(who[s], ask=(_advanced(key),), watch=(_advanced(key),))
    for service in SERVICES:  # a service's node and endpoint tokens, under its own node name
        b.add(
            who[service],
            tokens=(f"@ros2_lv/*/*/*/*/NN/*/*/{service}", f"@ros2_lv/*/*/*/*/*/*/*/{service}/**"),
        )
    b.add(who[ROS2_IDENTITY], tokens=(ROS2_GRAPH,), watch=(ROS2_GRAPH,))


def shared_ros_names(robots: Sequence[str], settings=None) -> list[str]:
    """The ROS 2 topics of ``robots`` that are outside every robot's namespace (the inputs'
    defaults /VelocityEncR, /cmd_vel, ...; the outputs /odom, /tf, ... of a bridge, whose
    namespace is the robot's own DDS): with --robots, each robot's identities share them, so
    another robot's localisation may publish what this robot's bridge forwards (an outside
    tester's: only the inputs were named)."""
    from ..config import Settings
    from ..ros2 import ros2_topics

    p = (settings or Settings()).ros2
    names = {topic.name for r in robots for topic in ros2_topics(p, r).all()}
    return sorted(n for n in names if not any(n.startswith(f"/{r}/") for r in robots))


def grants(robots: Sequence[str] = (), settings=None) -> dict[str, Grants]:
    """What each identity may do. ``robots``: per-namespace identities (``robot1/localisation``,
    ...) instead of fleet-wide ones; ``settings``: an odos Settings whose ``ros2`` section names
    the ROS 2 topics (None: the defaults)."""
    check_contract()
    if settings is None:
        from ..config import Settings

        settings = Settings()
    b = _Builder()
    everything = ("**", ROS2_GRAPH)
    # read-only queries: every service's info, lookups and statics (never set_pose)
    readable = [INFO_ALL]
    for ns, prefix in [(r, f"{r}/") for r in robots] or [("*", "")]:
        _robot_grants(b, ns, prefix, settings)
        keys = Keys.matching(ns)
        readable += [
            getattr(keys, q) for q, (_, askers) in QUERYABLES.items() if "monitor" in askers
        ]
    readable = tuple(dict.fromkeys(readable))
    b.add("monitor", subscribe=everything, ask=readable, watch=everything)
    for identity in [i for i in b.by_identity if i.split("/")[-1] == "operator"]:
        b.add(identity, subscribe=everything, ask=readable, watch=everything)
    return b.by_identity


def acl(grants_by_identity: dict[str, Grants] | None = None) -> dict:
    """The router's ``access_control`` section: default deny, one policy per identity."""
    grants_by_identity = grants_by_identity or grants()
    rules, subjects, policies = [], [], []
    for identity, g in grants_by_identity.items():
        own = []
        tag = identity.replace("/", "__")

        def rule(kind: str, messages: list[str], flows: list[str], keys, tag=tag, own=own):
            if not keys:
                return
            rid = f"{tag}_{kind}"
            rules.append(
                {
                    "id": rid,
                    "messages": messages,
                    "flows": flows,
                    "permission": "allow",
                    "key_exprs": list(keys),
                }
            )
            own.append(rid)

        rule("publish", ["put", "delete"], ["ingress"], g.publish)
        # pitfall 2: without egress declare_subscriber a Publisher never learns of subscribers;
        # on any key, since a subscription on `**` or `ns/*` must reach it whole
        rule("publish_matching", ["declare_subscriber"], ["egress"], ("**",) if g.publish else ())
        rule("subscribe", ["declare_subscriber"], ["ingress"], g.subscribe)
        rule("subscribe_data", ["put", "delete"], ["egress"], g.subscribe)
        rule("serve", ["declare_queryable", "reply"], ["ingress"], g.serve)
        # a query on `odos/info/**` must reach the info queryable whole; the server receives
        # queries only for what it was allowed to declare
        rule("serve_queries", ["query"], ["egress"], ("**",) if g.serve else ())
        rule("ask", ["query"], ["ingress"], g.ask)
        rule("ask_replies", ["reply", "declare_queryable"], ["egress"], g.ask)
        rule("tokens", ["liveliness_token"], ["ingress"], g.tokens)
        rule("watch", ["liveliness_query", "declare_liveliness_subscriber"], ["ingress"], g.watch)
        rule("watch_tokens", ["liveliness_token", "reply"], ["egress"], g.watch)
        subjects.append({"id": tag, "cert_common_names": [identity]})
        policies.append({"id": f"{tag}_policy", "rules": own, "subjects": [tag]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
