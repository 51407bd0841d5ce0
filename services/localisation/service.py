"""localisation: ``{ns}/wheels`` -> WheelOdometry -> nav_msgs/Odometry on ``{ns}/odom``.

``localisation.namespaces`` lets one process localise several robots (a fleet on one external
unit): every robot keeps its own keys, frames, state, set_pose and liveliness token.

The Odometry is stamped with the encoder sample's stamp, frame_id odom_frame_id, child_frame_id
base_frame_id, twist in the child frame. ``{ns}/localisation/set_pose`` moves the estimate.
"""

from __future__ import annotations

import msgspec
import zenoh

from schemas import Codec, Keys, Odometry, SetPose, Time, WheelEncoders
from schemas.codec import DecodeError

from odos.odometry import Status
from odos.runtime import Node, query_parameters, service_main
from .core import Localisation, MissingReading


def setup(node: Node):
    """One robot, or every robot of localisation.namespaces, each with its own state."""
    namespaces = node.settings.localisation.namespaces or [node.settings.ns]
    node.namespaces = list(namespaces)
    for ns in namespaces:
        serve_robot(node, msgspec.structs.replace(node.settings, ns=ns))
    return None


def serve_robot(node: Node, settings) -> None:
    keys = Keys(settings.ns)
    loc = Localisation(settings)
    odom = node.publisher(keys.odom, Odometry, ros2_topic="odom", settings=settings)
    key = keys.wheels

    def on_wheels(msg: WheelEncoders) -> None:
        try:
            update = loc.update(msg)
        except MissingReading as exc:
            node.reject(key, str(exc))
            return
        if update.reset:
            node.log.warning("%s: %s", key, update.reason)
        if update.status is Status.REJECTED:
            node.reject(key, update.reason)
            return
        if update.gap:
            node.counters["gaps"] += 1
            node.log.warning("%s: %s", key, update.reason)
        odom.put(loc.message(msg.header.stamp))

    node.subscribe(key, WheelEncoders, on_wheels)
    set_pose_codec = Codec(SetPose)

    def on_set_pose(query: zenoh.Query) -> None:
        try:
            if query.payload is not None and query.payload.to_bytes():
                req = set_pose_codec.decode(query.payload.to_bytes())
            else:
                params = query_parameters(query)
                req = msgspec.convert({k: float(v) for k, v in params.items()}, SetPose)
            loc.odometry.set_pose(req.x, req.y, req.yaw)
        except (DecodeError, ValueError, msgspec.ValidationError) as exc:
            node.reject(keys.set_pose, str(exc))
            query.reply_err(f"set_pose rejected: {exc}")
            return
        node.log.info("%s: pose set to x=%.3f y=%.3f yaw=%.3f", settings.ns, req.x, req.y, req.yaw)
        last = loc.odometry.stamp
        stamp = Time.from_sec(last) if last is not None else Time()
        query.reply(query.key_expr, odom.codec.encode(loc.message(stamp)),
                    encoding=zenoh.Encoding(odom.codec.encoding))

    node.queryable(keys.set_pose, on_set_pose)


def main(argv=None) -> int:
    return service_main(
        "localisation", ["kinematics", "localisation", "ros2"],
        "Integrate wheel motion into nav_msgs/Odometry (exact arc, honest covariance).",
        "python -m services.localisation -e tcp/127.0.0.1:7447 --wheel-radius 0.0505",
        setup, argv)
