"""tf_tree: statics on ``{ns}/tf_static`` (published once and answered to late joiners by a
queryable on the same key), odom -> base_footprint and the wheel joints on ``{ns}/tf``, and
``{ns}/tf/lookup?target=A&source=B&time=T`` answered from its TF buffer."""

from __future__ import annotations

import time

import zenoh

from odos.runtime import Node, query_parameters, service_main
from odos.tf import TransformError, transform_stamped
from schemas import Codec, JointState, Odometry, TFMessage, Time, TransformStamped

from .core import REFUSED, TfTree


def parse_lookup(parameters: dict[str, str]) -> tuple[str, str, int]:
    """target, source and time (ns; the request's time is in seconds, 0 = latest)."""
    missing = [k for k in ("target", "source") if not parameters.get(k)]
    if missing:
        raise ValueError(f"lookup needs {' and '.join(missing)} (?target=A&source=B&time=T)")
    try:
        t = float(parameters.get("time", "0") or 0)
    except ValueError:
        raise ValueError(f"time: {parameters['time']!r} is not a number of seconds") from None
    return parameters["target"], parameters["source"], round(t * 1e9)


def setup(node: Node):
    tree = TfTree(node.settings)
    tf_pub = node.publisher(node.keys.tf, TFMessage, ros2_topic="tf")
    static_pub = node.publisher(
        node.keys.tf_static, TFMessage, ros2_topic="tf_static", latched=True
    )
    statics = tree.static_message(Time.now())
    static_payload = static_pub.codec.encode(statics)

    def joints_to_tf(msg: JointState) -> TFMessage | None:
        now = time.time()
        tree.clock_now(now)
        out = tree.from_joint_state(msg, received=now)
        return out if out.transforms else None

    def odom_to_tf(msg: Odometry) -> TFMessage:
        now = time.time()
        tree.clock_now(now)
        return tree.from_odometry(msg, received=now)

    # a refused message (frames, a stamp the time policy refuses, a quaternion that is not unit)
    # is one line under its reason, counted, rate-limited: never a traceback
    on_odom = node.relay(node.keys.odom, odom_to_tf, tf_pub.put, REFUSED, tree.warnings)
    on_joints = node.relay(node.keys.joint_states, joints_to_tf, tf_pub.put, REFUSED, tree.warnings)

    ts_codec = Codec(TransformStamped)

    def on_lookup(query: zenoh.Query) -> None:
        try:
            target, source, t_ns = parse_lookup(query_parameters(query))
            tf, at = tree.buffer.lookup_transform(target, source, t_ns)
        except TransformError as exc:
            query.reply_err(f"{type(exc).__name__}: {exc}")
            return
        except ValueError as exc:
            query.reply_err(f"InvalidArgument: {exc}")
            return
        msg = transform_stamped(target, source, Time.from_nanoseconds(at), tf)
        query.reply(  # on its own key (a wildcard query's key is no reply a secured router passes)
            node.keys.tf_lookup, ts_codec.encode(msg), encoding=zenoh.Encoding(ts_codec.encoding)
        )

    def on_static_query(query: zenoh.Query) -> None:
        query.reply(
            node.keys.tf_static, static_payload, encoding=zenoh.Encoding(static_pub.codec.encoding)
        )

    node.subscribe(node.keys.odom, Odometry, on_odom)
    node.subscribe(node.keys.joint_states, JointState, on_joints)
    node.queryable(node.keys.tf_lookup, on_lookup, answers="geometry_msgs/msg/TransformStamped")
    node.queryable(node.keys.tf_static, on_static_query, answers="tf2_msgs/msg/TFMessage")
    static_pub.put(statics)  # and, with ros2 on, once into the transient-local ROS cache
    node.log.info(
        "%d static transforms from %s",
        len(statics.transforms),
        node.settings.robot_description or "the bundled Puzzlebot URDF",
    )
    return None


def main(argv=None) -> int:
    return service_main(
        "tf_tree",
        [
            "frames",
            "tf_tree",
            "ros2",
            # the one time policy (odos.odometry.stamps) with localisation's clock keys
            "localisation.clock_tolerance",
            "localisation.resync_samples",
            "localisation.time_jump_reset",
            "localisation.max_gap",
        ],
        "Publish the TF tree (URDF statics, odom -> base_footprint, wheel joints); answer lookups.",
        "python -m services.tf_tree -e tcp/127.0.0.1:7447 --map-to-odom 1,2,0,0,0,0.5",
        setup,
        argv,
    )
