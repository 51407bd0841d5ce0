"""ROS 2 on the wire, the Zenoh side: one service's ROS node for one robot.

rmw_zenoh: a node liveliness token, a publisher (``MP``) or subscriber (``MS``) token with its
QoS for every endpoint, the 33-byte attachment on every sample, and tf_static served as
rmw_zenoh_cpp serves a RELIABLE + TRANSIENT_LOCAL topic (an AdvancedPublisher with a cache of
``depth`` samples, publisher detection and sporadic-heartbeat miss detection), so a late
subscriber fetches the whole static tree. Bridge: CDR on the bridge's keys; transient-local as
zenoh-bridge-ros2dds offers it (cache and publisher detection). The pure half (keys, tokens,
CDR, QoS) is odos.ros2.

The services keep speaking schemas Structs: a publisher here takes the same Struct as the
native one, a subscriber hands its handler a Struct and the sample's stamp.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable

import zenoh
import zenoh.ext

from schemas.messages import _Msg

from ..config import Settings
from ..ros2 import (
    AttachmentError,
    CdrError,
    RosTopic,
    bridge_key,
    decode,
    domain_id,
    encode,
    encode_attachment,
    endpoint_token,
    gid_of,
    node_token,
    output_namespace,
    rmw_zenoh_key,
    ros2_topics,
    source_timestamp_ns,
    typestore,
)
from .session import SubscriberMatch

#: rmw_zenoh_cpp's SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD (s) for RELIABLE + TRANSIENT_LOCAL.
HEARTBEAT_PERIOD_S = 0.5


class Ros2Publisher:
    """Puts a Struct as CDR on its ROS topic (with the attachment in the rmw_zenoh format)."""

    def __init__(self, link: Ros2Link, topic: RosTopic):
        self.topic = topic
        self.key = link.key(topic)
        session = link.session
        reliability = (
            zenoh.Reliability.RELIABLE if topic.qos.reliable else zenoh.Reliability.BEST_EFFORT
        )
        if topic.qos.transient_local:
            miss = (
                zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=HEARTBEAT_PERIOD_S)
                if link.format == "rmw_zenoh" and topic.qos.reliable
                else None
            )
            self._pub = zenoh.ext.declare_advanced_publisher(
                session,
                self.key,
                congestion_control=zenoh.CongestionControl.DROP,
                reliability=reliability,
                cache=zenoh.ext.CacheConfig(topic.qos.depth),
                sample_miss_detection=miss,
                publisher_detection=True,
            )
        else:  # rmw_zenoh: DROP unless RELIABLE + KEEP_ALL, which odos never offers
            self._pub = session.declare_publisher(
                self.key, congestion_control=zenoh.CongestionControl.DROP, reliability=reliability
            )
        link.entities.append(self._pub)
        #: a volatile topic nobody reads costs no CDR; a latched one is always put (its cache)
        self._matching = None if topic.qos.transient_local else SubscriberMatch(self._pub)
        if self._matching is not None:
            link.entities.append(self._matching)
        if link.format == "bridge":  # its keys carry no type and it declares no token: odos
            link.node.endpoints["publishes"][self.key] = topic.ros_type  # topic list reads it here
        self.gid = b""
        self._sequence = itertools.count(1)
        if link.format == "rmw_zenoh":
            token = link.endpoint_token("MP", topic)
            self.gid = gid_of(token)
            link.declare_token(token)

    def put(self, msg: _Msg) -> None:
        if self._matching is not None and not self._matching:
            return  # nobody on the ROS side reads it now
        payload = encode(msg)
        if self.gid:
            self._pub.put(
                payload,
                attachment=encode_attachment(next(self._sequence), time.time_ns(), self.gid),
            )
        else:
            self._pub.put(payload)


class Ros2Link:
    """A service's ROS 2 node for one robot (``settings`` carries the robot's ns)."""

    def __init__(self, node, settings: Settings):
        p = settings.ros2
        self.node = node
        self.session: zenoh.Session = node.session
        self.format = p.format
        self.bridge_namespace = p.bridge_namespace
        self.topics = ros2_topics(p, settings.ns)
        self.domain_id = domain_id(p)
        self.namespace = output_namespace(p, settings.ns)
        self.node_name = node.service
        self.zid = str(self.session.info.zid())
        self.entities: list = []
        self.node_id = node.next_ros2_id()
        # the CDR typestore (0.18 CPU-s) is built now, before any subscription: built by the
        # first message instead, it held that message 0.15-0.3 s (measured in test_imu's
        # bridged gyro, whose first sample then came that late), and a stream whose first
        # sample came late learns a clock offset that far behind its own for some 100 samples
        typestore()
        if self.format == "rmw_zenoh":
            self.declare_token(
                node_token(self.domain_id, self.zid, self.node_id, self.namespace, self.node_name)
            )

    def key(self, topic: RosTopic) -> str:
        if self.format == "rmw_zenoh":
            return rmw_zenoh_key(self.domain_id, topic.name, topic.ros_type)
        return bridge_key(self.bridge_namespace, topic.name)

    def endpoint_token(self, kind: str, topic: RosTopic) -> str:
        return endpoint_token(
            self.domain_id,
            self.zid,
            self.node_id,
            self.node.next_ros2_id(),
            kind,
            self.namespace,
            self.node_name,
            topic.name,
            topic.ros_type,
            topic.qos,
        )

    def declare_token(self, key: str) -> None:
        self.entities.append(self.session.liveliness().declare_token(key))

    def publisher(self, topic: RosTopic) -> Ros2Publisher:
        return Ros2Publisher(self, topic)

    def subscribe(
        self,
        topic: RosTopic,
        msg_type: type[_Msg],
        handler: Callable[[_Msg, int], None],
        batch_period: float = 0.0,
    ) -> None:
        """``handler(msg, stamp_ns)``: the stamp is the sender's clock where the format carries
        one (rmw_zenoh's attachment; the sample's Zenoh timestamp through a bridge with
        timestamping on) and the receipt time otherwise. Bad samples are rejected, counted
        and logged by the node under the topic's name; they never reach the handler.
        ``batch_period`` > 0: taken in batches every that many seconds (Node.batched_subscriber)."""
        node = self.node
        rmw = self.format == "rmw_zenoh"
        received = f"received {topic.name}"

        def deliver(arg: tuple[_Msg, int]) -> None:
            handler(*arg)

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                if rmw:
                    raw = sample.attachment
                    stamp_ns = source_timestamp_ns(None if raw is None else raw.to_bytes())
                elif sample.timestamp is not None:
                    stamp_ns = sample.timestamp.get_time_as_ntp64().as_nanos()
                else:
                    stamp_ns = time.time_ns()
                msg = decode(sample.payload.to_bytes(), msg_type)
            except (AttachmentError, CdrError) as exc:
                node.reject(topic.name, str(exc))
                return
            node.call_handler(deliver, (msg, stamp_ns), topic.name, count=received)

        if batch_period > 0:  # a copy off the critical path: room for its whole period
            node.batched_subscriber(self.key(topic), on_sample, batch_period, node.COPY_QUEUE)
        else:
            self.entities.append(self.session.declare_subscriber(self.key(topic), on_sample))
        if not rmw:  # rmw_zenoh's token below says it; a bridge key carries no type
            node.endpoints["subscribes"][self.key(topic)] = topic.ros_type
        if rmw:
            self.declare_token(self.endpoint_token("MS", topic))


def subscribe_wheel_speeds(
    node, settings: Settings, on_wheels: Callable, batch_period: float = 0.0
) -> None:
    """The robot's wheel speed topics (std_msgs/Float32, rad/s, one per wheel) paired by stamp
    (odos.ros2.WheelPairer) into WheelEncoders handed to ``on_wheels``: what encoder_bridge
    republishes on {ns}/wheels, and what localisation integrates directly when the wheels come
    from ROS 2 (no process hop between the robot's topics and the odometry). Refused and
    unpaired samples are counted and logged by ``node`` under the topic's name.
    ``batch_period`` > 0: the samples are taken in batches every that many seconds."""
    from schemas import Float32, Header, Time, WheelEncoders

    from ..ros2 import PairingError, WheelPairer

    link = node.ros2(settings)
    window = settings.ros2.wheel_pair_window
    loc = settings.localisation
    pairer = WheelPairer(window, loc.clock_tolerance, loc.resync_samples, loc.time_jump_reset)
    frame = settings.frame(settings.frames.base_frame_id)
    topics = link.topics
    names = {"right": topics.right_wheel.name, "left": topics.left_wheel.name}

    def on_speed(side: str):
        topic = names[side]

        def handler(msg, stamp_ns: int) -> None:
            try:
                pair = pairer.add(side, stamp_ns, msg.data, received=time.time())
            except PairingError as exc:
                node.reject(topic, str(exc))
                return
            for lost in pairer.take_dropped():  # counted under the unpaired sample's topic
                node.reject(
                    names[lost],
                    f"unpaired {lost} sample: its partner never came (window {window:g} s)",
                )
            if pair is not None:
                on_wheels(
                    WheelEncoders(
                        header=Header(stamp=Time.from_nanoseconds(pair.stamp_ns), frame_id=frame),
                        right_speed=pair.right_speed,
                        left_speed=pair.left_speed,
                    )
                )

        return handler

    link.subscribe(topics.right_wheel, Float32, on_speed("right"), batch_period)
    link.subscribe(topics.left_wheel, Float32, on_speed("left"), batch_period)
