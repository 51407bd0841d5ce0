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
from odos.odometry.gyro import BIAS_JUMP_WINDOW_S
from odos.odometry.state import StateFileError, StateWriter, read_state_file
from odos.runtime import (
    Node,
    query_parameters,
    served_namespaces,
    service_main,
    subscribe_wheel_speeds,
)
from schemas import Codec, Imu, Keys, Odometry, SetPose, Time, WheelEncoders
from schemas.codec import DecodeError

from .core import Localisation, MissingReading


def setup(node: Node):
    """One robot, or every robot of localisation.namespaces, each with its own state."""
    namespaces = served_namespaces(node.settings, node.service)
    node.namespaces = namespaces
    if len(namespaces) > 1:  # a fleet process: its robots' samples taken in batches
        node.batch_period = node.settings.localisation.fleet_batch_period
    for ns in namespaces:
        serve_robot(node, msgspec.structs.replace(node.settings, ns=ns))
    return None


def serve_robot(node: Node, settings) -> None:
    keys = Keys(settings.ns)
    loc = Localisation(settings)
    odom = node.publisher(keys.odom, Odometry, ros2_topic="odom", settings=settings)
    key = keys.wheels
    if settings.encoder_source == "ros2":  # its pairs come from the robot's two topics
        topics = node.ros2(settings).topics
        key = f"{topics.right_wheel.name}+{topics.left_wheel.name}"
    state = wire_state_file(node, loc, state_path(settings), settings.ns)

    def integrate(msg: WheelEncoders, received: float, source: str | None) -> None:
        try:  # a sample of another instance is checked first; it switches only once confirmed
            update = loc.update(msg, received=received, source=source)
        except MissingReading as exc:
            node.reject(key, str(exc))
            return
        if update.source_changed:
            node.count_robot(settings.ns, "source restarts")
            node.warn_limited(f"{key} source", f"{settings.ns}: {update.reason}")
        if update.reset or update.resync:
            node.count_robot(settings.ns, "resets" if update.reset else "resynchronised")
            node.warn_limited(f"{key} reset", f"{key}: {update.reason}")
        if update.status is Status.REJECTED:
            node.reject(key, update.reason)
            return
        if update.slip:
            node.count_robot(settings.ns, "slip rejected")
        if update.gap:
            node.count_robot(settings.ns, "gaps")
            node.warn_limited(f"{key} gap", f"{key}: {update.reason}")
        odom.put(loc.message(loc.stamp_of(msg)))
        state.offer()
        gyro = loc.odometry.gyro
        if update.gyro_event == "fusing":  # say when the gyro comes and goes (hysteresis: once)
            node.count_robot(settings.ns, "gyro fusion began")
            node.log.info("%s: gyro fused (%s)", settings.ns, keys.imu)
        elif update.gyro_event == "lost":
            node.count_robot(settings.ns, "gyro lost: wheels alone")
            node.log.warning(
                "%s: no gyro sample on %s covers the wheels' stamp %.3f: wheels alone. The gyro "
                "is %s",
                settings.ns,
                keys.imu,
                loc.odometry.stamp,
                gyro.diagnosis(loc.odometry.stamp),
            )
        elif update.gyro_event == "bias jump":
            node.count_robot(settings.ns, "gyro bias re-learnt")
            node.warn_limited(
                f"{keys.imu} bias",
                f"{settings.ns}: the gyro on {keys.imu} disagreed with the wheels for "
                f"{BIAS_JUMP_WINDOW_S:g} s: its bias jumped by {update.bias_jump:+.4f} rad/s; "
                f"re-learnt, the heading follows the wheels",
            )

    def on_wheels(arg: tuple[WheelEncoders, str | None]) -> None:
        msg, source = arg
        for ready in loc.offer_wheels(msg, time.time(), source):
            integrate(*ready)

    def on_imu(msg: Imu) -> None:
        reason, ready = loc.offer_imu(msg, time.time())
        if reason:
            node.reject(keys.imu, reason)
        for item in ready:
            integrate(*item)

    if settings.encoder_source == "ros2":
        # the robot's own wheel topics, paired here: no encoder_bridge hop on the odometry's
        # path (encoder_bridge still republishes the pairs on {ns}/wheels for other tools);
        # speeds name no instance (and are not cumulative: nothing to bridge across a restart)
        subscribe_wheel_speeds(node, settings, lambda msg: on_wheels((msg, None)))
    else:
        # each sample names the encoder_bridge instance that sent it: a restarted bridge (a
        # new instance, new counters) is a new reference, whatever its pid
        node.subscribe(key, WheelEncoders, on_wheels, with_source=True)
    if loc.pairing is not None:
        node.subscribe(keys.imu, Imu, on_imu)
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
        state.offer(urgent=True)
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


def state_path(settings) -> str:
    """The robot's state file (one per namespace when one process serves a fleet)."""
    path = settings.localisation.state_file
    if not path or not settings.localisation.namespaces:
        return path
    return f"{path}.{settings.ns.replace('/', '_')}"


#: s: a state file written further ahead of this computer's clock says that a clock is off
STATE_AHEAD_S = 60.0


class StateKeeper:
    """Wires the library's state file (odos.odometry.state) to one robot: restored at start
    (checked whole first: a bad file is one line and the configured initial pose), offered
    after each odom, written by the StateWriter's own thread, last written at close."""

    OFFER_S = 0.1  # a snapshot is taken at most this often (the writer writes every 0.2 s)

    def __init__(self, node: Node, loc: Localisation, path: str, ns: str):
        self.node, self.loc, self.path, self.ns = node, loc, path, ns
        self.writer: StateWriter | None = None
        self._last = 0.0

    def load(self) -> None:
        try:
            saved = read_state_file(self.path)
            if saved is None:
                return
            if saved.ns is not None and saved.ns != self.ns:  # checked before anything applied
                raise StateFileError(
                    f"{self.path} holds the state of robot {saved.ns!r}, not of {self.ns!r} "
                    f"(give each robot its own file)"
                )
            self.loc.odometry.restore(saved.odometry)
        except StateFileError as exc:
            self.node.count_robot(self.ns, "state file refused")
            self.node.log.warning(
                "localisation.state_file not used, starting from the initial pose: %s", exc
            )
            return
        o = self.loc.odometry
        self.node.count_robot(self.ns, "state restored")
        ahead = saved.written - time.time()
        if ahead > STATE_AHEAD_S:  # the pose holds; one of the two clocks does not
            self.node.count_robot(self.ns, "state written in the future")
            self.node.log.warning(
                "%s was written %.0f s in the future of this computer's clock: the clock is "
                "behind, or the one that wrote it was ahead (check NTP)",
                self.path,
                ahead,
            )
        self.node.log.info(
            "continuing from %s (written %.1f s ago; encoder reference of instance %s): "
            "x=%.3f y=%.3f yaw=%.3f",
            self.path,
            time.time() - saved.written,
            saved.odometry.source or "none",
            o.x,
            o.y,
            o.theta,
        )

    def start(self) -> None:
        self.writer = StateWriter(
            self.path,
            ns=self.ns,
            on_error=lambda exc: self.node.warn_limited(
                "state_file", f"localisation.state_file {self.path}: {exc}"
            ),
        )
        self.node.on_close(self.close)

    def close(self) -> None:
        """The last state written is the last integrated, not the last offered (offers are
        OFFER_S apart: a clean stop at 0.77 m/s kept a pose 15 mm behind)."""
        if self.writer is None:
            return
        with self.node.lock:
            self.writer.offer(self.loc.odometry.snapshot())
        self.writer.close()

    def offer(self, urgent: bool = False) -> None:
        """Hand the writer the current state (called under the node's lock; no I/O)."""
        if self.writer is None:
            return
        now = time.monotonic()
        if urgent or now - self._last >= self.OFFER_S:
            self._last = now
            self.writer.offer(self.loc.odometry.snapshot(), urgent=urgent)


def wire_state_file(node: Node, loc: Localisation, path: str, ns: str) -> StateKeeper:
    keeper = StateKeeper(node, loc, path, ns)
    if path:
        keeper.load()
        keeper.start()
    return keeper


def check_state_files(settings) -> None:
    """Every robot's state file can be written: a missing folder, a directory or a read-only
    folder is a configuration error before the service starts, never a log line a second."""
    for ns in settings.localisation.robots or [settings.ns]:
        path = state_path(msgspec.structs.replace(settings, ns=ns))
        if not path:
            continue
        folder = os.path.dirname(os.path.abspath(path))
        if os.path.isdir(path):
            raise ValueError(f"localisation.state_file: {path!r} is a directory, not a file")
        if not os.path.isdir(folder):
            raise ValueError(f"localisation.state_file: {path!r}: no folder {folder!r}")
        if not os.access(folder, os.W_OK):
            raise ValueError(f"localisation.state_file: {path!r}: {folder!r} is not writable")


def main(argv=None) -> int:
    return service_main(
        "localisation",
        ["kinematics", "frames", "localisation", "encoder_bridge.source", "ros2"],
        "Integrate wheel motion into nav_msgs/Odometry (exact arc, honest covariance).",
        "python -m services.localisation -e tcp/127.0.0.1:7447 --wheel-radius 0.0505",
        setup,
        argv,
        check=check_state_files,
    )
