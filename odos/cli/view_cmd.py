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
import queue
import signal
import sys
import threading
import time

import msgspec

from schemas import Codec, DecodeError, Keys, Odometry, Pose, TFMessage, Time

from ..bag import to_ros, typestore
from .common import CliError, add_zenoh, client_session, load

PATH_EVERY_NS = 100_000_000  # keep one pose of the path every 0.1 s


def add_parsers(sub) -> None:
    p = sub.add_parser("view", help="live view in Foxglove (WebSocket server on localhost)",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog="example:\n  odos view --port 8765\n"
                              "then open Foxglove and connect to ws://127.0.0.1:8765")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default loopback)")
    p.add_argument("--port", type=int, default=8765)
    p.add_argument("--duration", type=float, default=0.0, metavar="S",
                   help="stop after S seconds (0: until Ctrl-C)")
    add_zenoh(p)
    p.set_defaults(func=run)


def _timestamp(stamp: Time):
    from foxglove.messages import Timestamp
    return Timestamp(sec=stamp.sec, nsec=stamp.nanosec)


def _pose(pose: Pose):
    from foxglove.messages import Pose as FoxglovePose
    from foxglove.messages import Quaternion, Vector3
    p, q = pose.position, pose.orientation
    return FoxglovePose(position=Vector3(x=p.x, y=p.y, z=p.z),
                        orientation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w))


class FoxgloveBridge:
    """odos messages -> Foxglove channels. Typed handlers (decoded and validated Structs), called
    from one thread; the Zenoh callbacks only queue raw payloads."""

    def __init__(self, ns: str):
        import foxglove
        from foxglove.channels import (FrameTransformsChannel, PoseInFrameChannel,
                                       PosesInFrameChannel)
        self.store = typestore()
        msgdef, _ = self.store.generate_msgdef("nav_msgs/msg/Odometry", ros_version=2)
        self.tf_channel = FrameTransformsChannel("/tf")
        self.odom_channel = foxglove.Channel(
            f"/{ns}/odom", message_encoding="cdr",
            schema=foxglove.Schema(name="nav_msgs/msg/Odometry", encoding="ros2msg",
                                   data=msgdef.encode()))
        self.pose_channel = PoseInFrameChannel(f"/{ns}/pose")
        self.path_channel = PosesInFrameChannel(f"/{ns}/path")
        self.path: list = []
        self.last_path_ns = 0

    def on_tf(self, msg: TFMessage) -> None:
        from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Vector3
        out = []
        for t in msg.transforms:
            tr, q = t.transform.translation, t.transform.rotation
            out.append(FrameTransform(timestamp=_timestamp(t.header.stamp),
                                      parent_frame_id=t.header.frame_id,
                                      child_frame_id=t.child_frame_id,
                                      translation=Vector3(x=tr.x, y=tr.y, z=tr.z),
                                      rotation=Quaternion(x=q.x, y=q.y, z=q.z, w=q.w)))
        self.tf_channel.log(FrameTransforms(transforms=out))

    def on_odometry(self, msg: Odometry) -> None:
        from foxglove.messages import PoseInFrame, PosesInFrame
        typename = "nav_msgs/msg/Odometry"
        self.odom_channel.log(bytes(self.store.serialize_cdr(
            to_ros(typename, msgspec.to_builtins(msg)), typename)))
        stamp, frame = msg.header.stamp, msg.header.frame_id
        pose = _pose(msg.pose.pose)
        self.pose_channel.log(PoseInFrame(timestamp=_timestamp(stamp), frame_id=frame, pose=pose))
        t_ns = stamp.to_nanoseconds()
        if t_ns - self.last_path_ns >= PATH_EVERY_NS:
            self.path.append(pose)
            self.last_path_ns = t_ns
            self.path_channel.log(PosesInFrame(timestamp=_timestamp(stamp), frame_id=frame,
                                               poses=self.path[-5000:]))


def run(args: argparse.Namespace) -> int:
    try:
        import foxglove
    except ImportError:
        raise CliError("odos view needs foxglove-sdk: pip install 'odos[view]'") from None
    loaded = load(args)
    keys = Keys(loaded.settings.ns)
    try:
        server = foxglove.start_server(name="odos", host=args.host, port=args.port)
    except Exception as exc:
        raise CliError(f"cannot serve on {args.host}:{args.port} ({exc}); try --port") from None
    bridge = FoxgloveBridge(keys.ns)
    handlers = {"tf": (Codec(TFMessage), bridge.on_tf),
                "odom": (Codec(Odometry), bridge.on_odometry)}
    inbox: queue.Queue = queue.Queue(maxsize=10_000)

    def enqueue(kind):
        def on(sample):
            try:
                inbox.put_nowait((kind, sample.payload.to_bytes()))
            except queue.Full:  # a slow viewer drops frames instead of blocking Zenoh
                pass
        return on

    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    skipped = 0
    with client_session(loaded) as session:
        subs = [session.declare_subscriber(keys.tf, enqueue("tf")),
                session.declare_subscriber(keys.tf_static, enqueue("tf")),
                session.declare_subscriber(keys.odom, enqueue("odom"))]
        statics = [r.ok.payload.to_bytes() for r in session.get(keys.tf_static, timeout=2.0)
                   if r.ok is not None]
        print(f"odos view: Foxglove WebSocket server on ws://{args.host}:{server.port}",
              flush=True)
        last_static = 0.0
        start = time.monotonic()
        try:
            while not stop.is_set() and not (args.duration and time.monotonic() - start >=
                                             args.duration):
                if statics and time.monotonic() - last_static > 1.0:
                    # statics go out once a second, so a viewer that connects later has them
                    for raw in statics:
                        inbox.put(("tf", raw))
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
            for s in subs:
                s.undeclare()
            server.stop()
    return 0
