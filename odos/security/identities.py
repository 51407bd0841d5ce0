"""Who may do what on a secured odos deployment: the identities and the router's ACL.

Default deny. Each service may publish only its own outputs, subscribe only to its inputs,
serve only its own queryables and declare liveliness tokens only under its own name; `monitor`
(the odos tools) reads everything and writes nothing; `operator` is monitor plus cmd_vel and
set_pose. Identities are certificate common names (mutual TLS), which the router
authenticates: zids and interfaces are not authenticated (zenoh-security.md).

The Zenoh 1.10 ACL pitfalls, each handled here: flows are seen from the router (a subscriber
needs ingress declare_subscriber *and* egress put; a publisher needs egress declare_subscriber or
Publisher.put sends nothing); a rule's key expression must include the key that is declared
(a subscription on ``**`` is refused whole, not narrowed); queries need ingress query + egress
reply for the asker and egress query + ingress reply + ingress declare_queryable for the server;
liveliness has its own message kinds.
"""

from __future__ import annotations

from dataclasses import dataclass

SERVICES = ("encoder_bridge", "localisation", "tf_tree", "joint_states")
TOOLS = ("monitor", "operator")
IDENTITIES = (*SERVICES, *TOOLS)


@dataclass(frozen=True)
class Grants:
    """Key expressions an identity may use, by what it does with them."""

    publish: tuple[str, ...] = ()
    subscribe: tuple[str, ...] = ()
    serve: tuple[str, ...] = ()  # queryables it declares and answers
    ask: tuple[str, ...] = ()  # queries it sends
    tokens: tuple[str, ...] = ()  # liveliness tokens it declares
    watch: tuple[str, ...] = ()  # liveliness it queries and subscribes to


def _service(name: str, **grants) -> Grants:
    """A service's grants plus its bookkeeping: it serves its info and declares its token, and
    (before it starts) asks whether another instance of it already answers, so it may query its
    own name's tokens and info."""
    own = {
        "serve": (f"odos/info/*/{name}/*",),
        "tokens": (f"odos/alive/*/{name}/*",),
        "ask": (f"odos/info/*/{name}/*",),
        "watch": (f"odos/alive/*/{name}/*",),
    }
    for kind, keys in own.items():
        grants[kind] = tuple(dict.fromkeys((*grants.get(kind, ()), *keys)))
    return Grants(**grants)


def grants() -> dict[str, Grants]:
    """What each identity may do (keys of a one-chunk robot namespace: ``*/odom``)."""
    everything = ("**",)
    readable_queries = ("odos/**", "*/tf/lookup", "*/tf_static")
    return {
        "encoder_bridge": _service(
            "encoder_bridge",
            publish=("*/wheels", "*/ground_truth", "*/imu"),
            subscribe=("*/cmd_vel",),
            watch=("odos/alive/*/localisation/*",),  # the sim waits for it
        ),
        "localisation": _service(
            "localisation",
            publish=("*/odom",),
            subscribe=("*/wheels", "*/imu"),
            serve=("*/localisation/set_pose",),
        ),
        "tf_tree": _service(
            "tf_tree",
            publish=("*/tf", "*/tf_static"),
            subscribe=("*/odom", "*/joint_states"),
            serve=("*/tf/lookup", "*/tf_static"),
        ),
        "joint_states": _service(
            "joint_states",
            publish=("*/joint_states",),
            subscribe=("*/odom",),
        ),
        "monitor": Grants(subscribe=everything, ask=readable_queries, watch=everything),
        "operator": Grants(
            publish=("*/cmd_vel",),
            subscribe=everything,
            ask=(*readable_queries, "*/localisation/set_pose"),
            watch=everything,
        ),
    }


def acl(grants_by_identity: dict[str, Grants] | None = None) -> dict:
    """The router's ``access_control`` section: default deny, one policy per identity."""
    grants_by_identity = grants_by_identity or grants()
    rules, subjects, policies = [], [], []
    for identity, g in grants_by_identity.items():
        own = []

        def rule(kind: str, messages: list[str], flows: list[str], keys) -> None:
            if not keys:
                return
            rid = f"{identity}_{kind}"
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
        # pitfall 2: without egress declare_subscriber a Publisher never learns of subscribers
        rule("publish_matching", ["declare_subscriber"], ["egress"], g.publish)
        rule("subscribe", ["declare_subscriber"], ["ingress"], g.subscribe)
        rule("subscribe_data", ["put", "delete"], ["egress"], g.subscribe)
        rule("serve", ["declare_queryable", "reply"], ["ingress"], g.serve)
        rule("serve_queries", ["query"], ["egress"], g.serve)
        rule("ask", ["query"], ["ingress"], g.ask)
        rule("ask_replies", ["reply", "declare_queryable"], ["egress"], g.ask)
        rule("tokens", ["liveliness_token"], ["ingress"], g.tokens)
        rule("watch", ["liveliness_query", "declare_liveliness_subscriber"], ["ingress"], g.watch)
        rule("watch_tokens", ["liveliness_token", "reply"], ["egress"], g.watch)
        subjects.append({"id": identity, "cert_common_names": [identity]})
        policies.append({"id": f"{identity}_policy", "rules": own, "subjects": [identity]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
