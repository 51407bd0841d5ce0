"""localisation: ``{ns}/wheels`` -> WheelOdometry -> nav_msgs/Odometry on ``{ns}/odom``.

``localisation.namespaces`` lets one process localise several robots (a fleet on one external
unit): every robot keeps its own keys, frames, state, set_pose and liveliness token.

The Odometry is stamped with the encoder sample's stamp, frame_id odom_frame_id, child_frame_id
base_frame_id, twist in the child frame. ``{ns}/localisation/set_pose`` moves the estimate.
"""

from __future__ import annotations

import os
import time

import msgspec
import zenoh

from odos.odometry import Status
from odos.runtime import Node, query_parameters, service_main, subscribe_wheel_speeds
from schemas import Codec, Imu, Keys, Odometry, SetPose, Time, WheelEncoders, liveliness_key
from schemas.codec import DecodeError

from .core import Localisation, MissingReading


def setup(node: Node):
    """One robot, or every robot of localisation.namespaces, each with its own state."""
    namespaces = node.settings.localisation.robots or [node.settings.ns]
    node.namespaces = list(namespaces)
    for ns in namespaces:
        serve_robot(node, msgspec.structs.replace(node.settings, ns=ns))
    return None


def serve_robot(node: Node, settings) -> None:
    keys = Keys(settings.ns)
    loc = Localisation(settings)
    odom = node.publisher(keys.odom, Odometry, ros2_topic="odom", settings=settings)
    key = keys.wheels
    state = StateFile(node, loc, state_path(settings))
    state.load()

    def integrate(msg: WheelEncoders, received: float) -> None:
        try:
            update = loc.update(msg, received=received)
        except MissingReading as exc:
            node.reject(key, str(exc))
            return
        if update.reset or update.resync:
            node.counters["resets" if update.reset else "resynchronised"] += 1
            node.warn_limited(f"{key} reset", f"{key}: {update.reason}")
        if update.status is Status.REJECTED:
            node.reject(key, update.reason)
            return
        if update.slip:
            node.counters["slip rejected"] += 1
        if update.gap:
            node.counters["gaps"] += 1
            node.warn_limited(f"{key} gap", f"{key}: {update.reason}")
        odom.put(loc.message(loc.stamp_of(msg)))
        state.save_now_and_then()
        if update.gyro_event == "fusing":  # say when the gyro comes and goes
            node.counters["gyro fusion began"] += 1
            node.log.info("%s: gyro fused (%s)", settings.ns, keys.imu)
        elif update.gyro_event == "lost":
            node.counters["gyro lost: wheels alone"] += 1
            newest = loc.odometry.gyro.covered_until()
            node.log.warning(
                "%s: no gyro sample on %s covers the wheels' stamp %.3f (newest gyro stamp: "
                "%s): wheels alone. A gyro that stopped, or one on another clock",
                settings.ns,
                keys.imu,
                loc.odometry.stamp,
                "none" if newest is None else f"{newest:.3f}",
            )

    def on_wheels(msg: WheelEncoders) -> None:
        for ready in loc.offer_wheels(msg, time.time()):
            integrate(*ready)

    def on_imu(msg: Imu) -> None:
        reason, ready = loc.offer_imu(msg)
        if reason:
            node.reject(keys.imu, reason)
        for item in ready:
            integrate(*item)

    if settings.encoder_source == "ros2":
        # the robot's own wheel topics, paired here: no encoder_bridge hop on the odometry's
        # path (encoder_bridge still republishes the pairs on {ns}/wheels for other tools)
        subscribe_wheel_speeds(node, settings, on_wheels)
    else:
        node.subscribe(key, WheelEncoders, on_wheels)
    if loc.pairing is not None:
        node.subscribe(keys.imu, Imu, on_imu)
    watch_source_restarts(node, settings.ns, loc)
    set_pose_codec = Codec(SetPose)

    def on_set_pose(query: zenoh.Query) -> None:
        try:
            if str(query.key_expr) != keys.set_pose:  # get("**") must not move the robot
                raise ValueError(
                    f"the query names {str(query.key_expr)!r}; set_pose acts only "
                    f"on a query for {keys.set_pose} itself"
                )
            if query.payload is not None and query.payload.to_bytes():
                req = set_pose_codec.decode(query.payload.to_bytes())
            else:
                params = query_parameters(query)
                missing = [k for k in ("x", "y", "yaw") if k not in params]
                if missing:
                    raise ValueError(
                        f"set_pose needs x, y and yaw; {', '.join(missing)} "
                        f"missing (?x=1;y=2;yaw=0.5)"
                    )
                req = msgspec.convert({k: float(params[k]) for k in ("x", "y", "yaw")}, SetPose)
            loc.odometry.set_pose(req.x, req.y, req.yaw)
        except (DecodeError, ValueError, msgspec.ValidationError) as exc:
            node.reject(keys.set_pose, str(exc))
            query.reply_err(f"set_pose rejected: {exc}")
            return
        node.log.info("%s: pose set to x=%.3f y=%.3f yaw=%.3f", settings.ns, req.x, req.y, req.yaw)
        state.save()
        last = loc.odometry.stamp
        stamp = Time.from_sec(last) if last is not None else Time()
        query.reply(
            query.key_expr,
            odom.codec.encode(loc.message(stamp)),
            encoding=zenoh.Encoding(odom.codec.encoding),
        )

    node.queryable(
        keys.set_pose, on_set_pose, answers="nav_msgs/msg/Odometry", request=SetPose.ros_type
    )


def watch_source_restarts(node: Node, ns: str, loc: Localisation) -> None:
    """A new encoder_bridge (a new liveliness token) means new counters: its next sample is the
    reference, so a restarted bridge never shows as motion. The pose is kept."""
    known: dict[str, int] = {}

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        pid = int(str(sample.key_expr).rsplit("/", 1)[-1])
        before = known.get("pid")
        known["pid"] = pid
        if before is not None and before != pid:
            loc.odometry.source_restarted()
            node.counters["source restarts"] += 1
            node.log.info(
                "%s: encoder_bridge restarted (pid %d -> %d): its next sample is the reference",
                ns,
                before,
                pid,
            )

    sub = node.session.liveliness().declare_subscriber(
        liveliness_key(ns, "encoder_bridge", "*"),
        lambda s: node.call_handler(on_token, s, "encoder_bridge liveliness"),
        history=True,
    )
    node.keep(sub)


def state_path(settings) -> str:
    """The robot's state file (one per namespace when one process serves a fleet)."""
    path = settings.localisation.state_file
    if not path or not settings.localisation.namespaces:
        return path
    return f"{path}.{settings.ns.replace('/', '_')}"


class StateFile:
    """The odometry state on disk, written atomically a few times a second, read at start."""

    PERIOD_S = 0.2

    def __init__(self, node: Node, loc: Localisation, path: str):
        self.node, self.loc, self.path = node, loc, path
        self.last = 0.0

    def load(self) -> None:
        if not self.path or not os.path.exists(self.path):
            return
        try:
            with open(self.path, "rb") as fh:
                self.loc.odometry.restore(msgspec.json.decode(fh.read()))
        except (OSError, ValueError, TypeError, msgspec.DecodeError) as exc:
            self.node.log.warning("localisation.state_file %s: not used (%s)", self.path, exc)
            return
        o = self.loc.odometry
        self.node.counters["state restored"] += 1
        self.node.log.info(
            "continuing from %s: x=%.3f y=%.3f yaw=%.3f", self.path, o.x, o.y, o.theta
        )

    def save_now_and_then(self) -> None:
        now = time.monotonic()
        if self.path and now - self.last >= self.PERIOD_S:
            self.last = now
            self.save()

    def save(self) -> None:
        if not self.path:
            return
        tmp = f"{self.path}.tmp"
        try:
            with open(tmp, "wb") as fh:
                fh.write(msgspec.json.encode(self.loc.odometry.snapshot()))
            os.replace(tmp, self.path)
        except OSError as exc:
            self.node.warn_limited("state_file", f"localisation.state_file {self.path}: {exc}")


def main(argv=None) -> int:
    return service_main(
        "localisation",
        ["kinematics", "frames", "localisation", "encoder_bridge.source", "ros2"],
        "Integrate wheel motion into nav_msgs/Odometry (exact arc, honest covariance).",
        "python -m services.localisation -e tcp/127.0.0.1:7447 --wheel-radius 0.0505",
        setup,
        argv,
    )
