"""``odos view``: a live view in Foxglove through foxglove-sdk's WebSocket server (localhost).

Channels (connect Foxglove to ws://127.0.0.1:8765):
- ``/tf``: foxglove.FrameTransforms from ``{ns}/tf`` and ``{ns}/tf_static`` (3D panel's frames);
- ``/{ns}/odom``: nav_msgs/msg/Odometry in ROS 2 CDR, so the 3D panel draws the pose with its
  covariance ellipse, exactly as from a ROS 2 robot;
- ``/{ns}/pose``: foxglove.PoseInFrame; ``/{ns}/path``: foxglove.PosesInFrame, the path so far.
Zenoh callbacks only enqueue; conversion and logging happen in the main thread.
"""

from __future__ import annotations

import argparse
import contextlib
import queue
import sys
import threading
import time

import msgspec

from schemas import (
    Codec,
    DecodeError,
    JointState,
    Keys,
    Odometry,
    Pose,
    PoseStamped,
    TFMessage,
    Time,
)

from ..bag import to_ros, typestore
from ..runtime.signals import stop_on_signals
from ..tf import read_robot_description
from ..web import parse_http
from .common import CliError, add_zenoh, client_session, load
from .view_web import start_web

PATH_EVERY_NS = 100_000_000  # keep one pose of the path every 0.1 s


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "view",
        help="live view: a page on http://127.0.0.1:8080/ and Foxglove's WebSocket server",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="example:\n  odos view --port 8765\n"
        "then open http://127.0.0.1:8080/ in a browser, or connect Foxglove to "
        "ws://127.0.0.1:8765",
    )
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default loopback)")
    p.add_argument("--port", type=int, default=8765)
    p.add_argument(
        "--http",
        default="127.0.0.1:8080",
        metavar="HOST:PORT",
        help="also serve the live page here (default 127.0.0.1:8080; 'off': none); off "
        "loopback, the URL carries an access token",
    )
    p.add_argument(
        "--ground-truth",
        default="{ns}/ground_truth",
        metavar="KEY",
        help="PoseStamped key drawn as the ground truth on the page (a motion-capture topic; "
        "{ns}: each robot's namespace; default the simulator's {ns}/ground_truth)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=0.0,
        metavar="S",
        help="stop after S seconds (0: until Ctrl-C)",
    )
    add_zenoh(p)
    p.set_defaults(func=run)


def _timestamp(stamp: Time):
    from foxglove.messages import Timestamp

    return Timestamp(sec=stamp.sec, nsec=stamp.nanosec)


def _pose(pose: Pose):
    from foxglove.messages import Pose as FoxglovePose
    from foxglove.messages import Quaternion, Vector3

    p, q = pose.position, pose.orientation
    return FoxglovePose(
        position=Vector3(x=p.x, y=p.y, z=p.z), orientation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w)
    )


class FoxgloveBridge:
    """odos messages -> Foxglove channels. Typed handlers (decoded and validated Structs), called
    from one thread; the Zenoh callbacks only queue raw payloads."""

    #: poses of the path sent per update: the path goes out incrementally, as line segments
    #: that the 3D panel keeps, never re-sent whole
    PATH_CHUNK = 10

    def __init__(self, ns: str):
        from foxglove.channels import FrameTransformsChannel, PoseInFrameChannel, SceneUpdateChannel

        self.store = typestore()
        self.tf_channel = FrameTransformsChannel("/tf")
        self.odom_channel = self._ros_channel(f"/{ns}/odom", "nav_msgs/msg/Odometry")
        self.joints_channel = self._ros_channel(f"/{ns}/joint_states", "sensor_msgs/msg/JointState")
        self.truth_channel = self._ros_channel(
            f"/{ns}/ground_truth", "geometry_msgs/msg/PoseStamped"
        )
        self.description_channel = self._ros_channel("/robot_description", "std_msgs/msg/String")
        self.pose_channel = PoseInFrameChannel(f"/{ns}/pose")
        self.path_channel = SceneUpdateChannel(f"/{ns}/path")
        self.path: list = []  # poses not yet sent
        self.last_point = None
        self.segments = 0
        self.last_path_ns = 0

    def _ros_channel(self, topic: str, typename: str):
        """A channel of a ROS 2 type in CDR, with the type's definition as its schema."""
        import foxglove

        msgdef, _ = self.store.generate_msgdef(typename, ros_version=2)
        return foxglove.Channel(
            topic,
            message_encoding="cdr",
            schema=foxglove.Schema(name=typename, encoding="ros2msg", data=msgdef.encode()),
        )

    def _cdr(self, typename: str, data: dict) -> bytes:
        return bytes(self.store.serialize_cdr(to_ros(typename, data), typename))

    def on_joint_state(self, msg: JointState) -> None:
        self.joints_channel.log(self._cdr("sensor_msgs/msg/JointState", msgspec.to_builtins(msg)))

    def on_ground_truth(self, msg: PoseStamped) -> None:
        self.truth_channel.log(self._cdr("geometry_msgs/msg/PoseStamped", msgspec.to_builtins(msg)))

    def robot_description(self, urdf: str) -> None:
        """The URDF, as robot_state_publisher latches it (the 3D panel draws the robot)."""
        self.description_channel.log(self._cdr("std_msgs/msg/String", {"data": urdf}))

    def on_tf(self, msg: TFMessage) -> None:
        from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Vector3

        out = []
        for t in msg.transforms:
            tr, q = t.transform.translation, t.transform.rotation
            out.append(
                FrameTransform(
                    timestamp=_timestamp(t.header.stamp),
                    parent_frame_id=t.header.frame_id,
                    child_frame_id=t.child_frame_id,
                    translation=Vector3(x=tr.x, y=tr.y, z=tr.z),
                    rotation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w),
                )
            )
        self.tf_channel.log(FrameTransforms(transforms=out))

    def on_odometry(self, msg: Odometry) -> None:
        from foxglove.messages import Point3, PoseInFrame

        typename = "nav_msgs/msg/Odometry"
        self.odom_channel.log(
            bytes(self.store.serialize_cdr(to_ros(typename, msgspec.to_builtins(msg)), typename))
        )
        stamp, frame = msg.header.stamp, msg.header.frame_id
        pose = _pose(msg.pose.pose)
        self.pose_channel.log(PoseInFrame(timestamp=_timestamp(stamp), frame_id=frame, pose=pose))
        t_ns = stamp.to_nanoseconds()
        if t_ns - self.last_path_ns >= PATH_EVERY_NS:
            p = msg.pose.pose.position
            self.path.append(Point3(x=p.x, y=p.y, z=p.z))
            self.last_path_ns = t_ns
            if len(self.path) >= self.PATH_CHUNK:
                self._send_path(stamp, frame)

    def _send_path(self, stamp, frame: str) -> None:
        """One more segment of the path: the points since the last one (joined to it)."""
        from foxglove.messages import (
            Color,
            LinePrimitive,
            LinePrimitiveLineType,
            SceneEntity,
            SceneUpdate,
        )

        points = ([self.last_point] if self.last_point is not None else []) + self.path
        self.last_point = self.path[-1]
        self.path = []
        self.segments += 1
        self.path_channel.log(
            SceneUpdate(
                entities=[
                    SceneEntity(
                        timestamp=_timestamp(stamp),
                        frame_id=frame,
                        id=f"path-{self.segments}",
                        lines=[
                            LinePrimitive(
                                type=LinePrimitiveLineType.LineStrip,
                                points=points,
                                thickness=0.01,
                                color=Color(r=0.1, g=0.5, b=1.0, a=1.0),
                            )
                        ],
                    )
                ]
            )
        )


class SubprotocolRelay:
    """Foxglove clients offer one of two names for the same protocol: the SDK's
    ``foxglove.sdk.v1`` and the original ``foxglove.websocket.v1`` (older Foxglove, Lichtblick).
    The SDK's server accepts only the first, so it listens on a private loopback port and this
    relay, on the public one, accepts both and speaks the SDK's name behind. Frames pass
    through unchanged."""

    PROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]

    def __init__(self, host: str, port: int, upstream_port: int):
        self.host, self.port, self.upstream_port = host, port, upstream_port
        self.loop = None
        self.ready = threading.Event()
        self.error: Exception | None = None
        self.thread = threading.Thread(target=self._run, name="foxglove-relay", daemon=True)

    def start(self) -> None:
        self.thread.start()
        self.ready.wait(10)
        if self.error is not None:
            raise CliError(f"cannot serve on {self.host}:{self.port} ({self.error}); try --port")

    def _run(self) -> None:
        import asyncio

        from websockets.asyncio.server import serve

        self.loop = asyncio.new_event_loop()

        async def main():
            try:
                async with serve(
                    self._client,
                    self.host,
                    self.port,
                    compression=None,
                    subprotocols=self.PROTOCOLS,
                    max_size=None,
                ) as server:
                    self.server = server
                    self.ready.set()
                    await server.serve_forever()
            except OSError as exc:
                self.error = exc
                self.ready.set()

        with contextlib.suppress(Exception):  # stopped
            self.loop.run_until_complete(main())

    async def _client(self, client) -> None:
        import asyncio

        from websockets.asyncio.client import connect

        async with connect(
            f"ws://127.0.0.1:{self.upstream_port}",
            compression=None,
            subprotocols=["foxglove.sdk.v1"],
            max_size=None,
        ) as upstream:

            async def pump(src, dst):
                async for frame in src:
                    await dst.send(frame)

            tasks = [
                asyncio.ensure_future(pump(client, upstream)),
                asyncio.ensure_future(pump(upstream, client)),
            ]
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in tasks:
                t.cancel()

    def stop(self) -> None:
        if self.loop is not None and getattr(self, "server", None) is not None:
            self.loop.call_soon_threadsafe(self.server.close)
        self.thread.join(5)


def run(args: argparse.Namespace) -> int:
    try:
        import foxglove
        import websockets  # noqa: F401 (the subprotocol relay)
    except ImportError:
        raise CliError(
            "odos view needs foxglove-sdk and websockets: pip install 'odos[view]'"
        ) from None
    if args.http not in ("off", "none", ""):
        parse_http(args.http)  # a bad --http stops odos view before anything starts
    loaded = load(args)
    keys = Keys(loaded.settings.ns)
    try:  # the SDK's server on a private loopback port; the relay takes the public one
        server = foxglove.start_server(name="odos", host="127.0.0.1", port=0)
    except Exception as exc:
        raise CliError(f"cannot start the Foxglove server ({exc})") from None
    relay = SubprotocolRelay(args.host, args.port, server.port)
    try:
        relay.start()
    except CliError:
        server.stop()
        raise
    bridge = FoxgloveBridge(keys.ns)
    handlers = {
        "tf": (Codec(TFMessage), bridge.on_tf),
        "odom": (Codec(Odometry), bridge.on_odometry),
        "joints": (Codec(JointState), bridge.on_joint_state),
        "truth": (Codec(PoseStamped), bridge.on_ground_truth),
    }
    urdf = read_robot_description(loaded.settings.robot_description)
    inbox: queue.Queue = queue.Queue(maxsize=10_000)

    def enqueue(kind):
        def on(sample):
            # a slow viewer drops frames instead of blocking Zenoh
            with contextlib.suppress(queue.Full):
                inbox.put_nowait((kind, sample.payload.to_bytes()))

        return on

    stop = stop_on_signals()  # SIGTERM, SIGINT; the handler itself takes no lock
    skipped = 0
    with client_session(loaded) as session:
        subs = [
            session.declare_subscriber(keys.tf, enqueue("tf")),
            session.declare_subscriber(keys.tf_static, enqueue("tf")),
            session.declare_subscriber(keys.odom, enqueue("odom")),
            session.declare_subscriber(keys.joint_states, enqueue("joints")),
            session.declare_subscriber(keys.ground_truth, enqueue("truth")),
        ]
        statics = [
            r.ok.payload.to_bytes()
            for r in session.get(keys.tf_static, timeout=2.0)
            if r.ok is not None
        ]
        print(f"odos view: Foxglove WebSocket server on ws://{args.host}:{args.port}", flush=True)
        try:
            page = start_web(args, loaded, session)
        except Exception:  # the port taken: nothing of the Foxglove side left behind
            for s in subs:
                s.undeclare()
            relay.stop()
            server.stop()
            raise
        last_static = 0.0
        start = time.monotonic()
        try:
            while not stop.is_set() and not (
                args.duration and time.monotonic() - start >= args.duration
            ):
                if time.monotonic() - last_static > 1.0:
                    # statics and the URDF go out once a second, so a viewer that connects
                    # later has them (latched, as in ROS)
                    for raw in statics:
                        # never a blocking put: this thread is the queue's only reader, so a
                        # full queue would wait for ever; a dropped resend comes again in 1 s
                        with contextlib.suppress(queue.Full):
                            inbox.put_nowait(("tf", raw))
                    bridge.robot_description(urdf)
                    last_static = time.monotonic()
                try:
                    kind, raw = inbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                codec, handler = handlers[kind]
                try:
                    handler(codec.decode(raw))
                except DecodeError as exc:
                    skipped += 1  # not an odos message: counted, said once, never fatal
                    if skipped == 1:
                        print(f"odos view: skipped a {kind} message ({exc})", file=sys.stderr)
        finally:
            if page is not None:
                page[0].stop()
                page[1].close()
            for s in subs:
                s.undeclare()
            relay.stop()
            server.stop()
    return 0
