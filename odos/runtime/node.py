"""The thin shell every service shares: typed publish and subscribe, liveliness, counters,
signal handling and clean shutdown.

A Node owns one Zenoh session. Subscription callbacks decode with msgspec, count and log bad
input (and never let it reach the core), then call the handler under the node's lock, so the core
sees one message at a time. Handlers are short (decode, integrate, encode, publish); nothing
blocks in them.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import itertools
import json
import logging
import os
import re
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Any, Generic, TypeVar

import msgspec
import zenoh

from schemas import (
    Codec,
    Keys,
    NodeInfo,
    info_key,
    is_instance,
    liveliness_key,
    parse_instance_key,
    type_from_encoding,
)
from schemas.codec import DecodeError, shorten
from schemas.messages import _Msg

from .. import __version__
from ..config import Settings, declared_parameters
from .processes import die_with_parent
from .session import SubscriberMatch, open_session
from .signals import stop_on_signals

M = TypeVar("M", bound=_Msg)


def setup_logging() -> None:
    logging.basicConfig(
        level=os.environ.get("ODOS_LOG_LEVEL", "INFO").upper(),
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )


class CallbackProfile:
    """``ODOS_PROFILE=FILE``: every subscription callback runs under cProfile (one profiler per
    Zenoh thread), written to FILE as pstats when the process stops. For bench.cost's
    breakdown per stage; off (and free) otherwise."""

    def __init__(self, path: str):
        self.path = path
        self.profiles: list = []
        self._local = threading.local()

    def wrap(self, callback: Callable) -> Callable:
        import cProfile

        def profiled(arg):
            prof = getattr(self._local, "prof", None)
            if prof is None:
                prof = self._local.prof = cProfile.Profile()
                self.profiles.append(prof)
            prof.enable()
            try:
                return callback(arg)
            finally:
                prof.disable()

        return profiled

    def dump(self) -> None:
        import pstats

        if self.profiles:
            stats = pstats.Stats(*self.profiles)
            stats.dump_stats(self.path)


@functools.cache
def callback_profile() -> CallbackProfile | None:
    """The process's profile under ODOS_PROFILE, read on first use, not at import (a process
    forked from a fork server that imported this module has its own environment)."""
    path = os.environ.get("ODOS_PROFILE")
    return CallbackProfile(path) if path else None


def profiled_callback(callback: Callable) -> Callable:
    profile = callback_profile()
    return profile.wrap(callback) if profile is not None else callback


#: A repeated warning (same reason) is logged at most once per this many seconds.
LOG_INTERVAL_S = 10.0


def reason_kind(reason: str) -> str:
    """The reason of an error without its values: 'nav_msgs/msg/Odometry: field ...' stays
    'nav_msgs/msg/Odometry', 'gap of 0.7 s' becomes 'gap of N s'. Counters and the log limiter
    group by it, so a flood of different values still makes one reason."""
    head = reason.split(":")[0] if ":" in reason[:80] else reason
    head = _HEX.sub("X", head)  # bytes shown in hex ('CDR header 517c5d90') are values too
    return _NUMBER.sub("N", head)[:80]


_HEX = re.compile(
    # never inside a number: '1.184e+05' was 'NX+N' (a counter named by nothing a user wrote)
    r"(?<![A-Za-z_\d.])(?=[0-9a-fA-F]*\d)(?=[0-9a-fA-F]*[a-fA-F])[0-9a-fA-F]{4,}(?![\w.+-])"
)
_NUMBER = re.compile(r"(?<![A-Za-z_\d])[-+]?\d[\d.e+]*(?![\d-])")

#: Distinct refusal counters a node keeps per robot it serves (``rejected <key>: <kind>``); any
#: further kind is counted as ``other reasons``: a stranger's bytes cannot grow the counters,
#: the info reply or the log without bound, whatever text a reason carries. Per robot: a fleet
#: process of 40 robots, nine reasons each, collapsed the last ones into "other reasons".
MAX_REFUSAL_KINDS = 256


#: Streaming outputs (odom, tf, joint_states, wheels, imu, ground_truth) are published from Zenoh
#: callbacks, where nothing may block: under congestion (a subscriber that stopped reading) a put
#: drops instead of waiting, so one stalled peer cannot stall the wheel callback, the pose, or
#: every other subscriber. The transport stays reliable; only a full queue drops. Odometry from
#: cumulative ticks loses no distance with a dropped wheel sample, and each odom holds the whole
#: pose, so the next one replaces a dropped one.
PUBLISHER_OPTIONS = {"congestion_control": zenoh.CongestionControl.DROP}
#: What never drops: latched outputs (tf_static, robot_description) published outside callbacks.
LATCHED_PUBLISHER_OPTIONS = {"congestion_control": zenoh.CongestionControl.BLOCK}


class HeldPuts(threading.local):
    """The outputs a batch thread's round produces, put together after the round's samples
    are handled (Node._work_off): the Python of many samples, then the Rust of their puts,
    each warm. Per thread: only the batch thread's own puts wait; every other thread (a
    query's reply, a latched output) puts at once. The round holds its node's lock from its
    first sample to its last put, so no other thread's handler (set_pose, a wheel topic's
    callback) runs between an output and its put: a set_pose reply was followed by odoms of
    the old pose, and a robot fed by a callback and by the round got its odoms out of order
    (an outside reviewer's). Only a node's own publishers are held: a component's (in a
    container, another node's lock) puts at once. An output waits at most for MAX samples'
    handling: with 25-100 robots a round is 5-20 samples, a few hundred us."""

    #: outputs held at most; the next put sends them
    MAX = 32

    held: list[tuple[str, zenoh.Publisher, bytes, bytes | None]] | None = None
    #: the key of the first held put that failed in this round (sent at MAX), or None
    failed: str | None = None

    def begin(self) -> list:
        self.held, self.failed = [], None
        return self.held

    def end(self) -> str | None:
        """No more holding; the first failed key of the round, if any."""
        self.held = None
        return self.failed

    @staticmethod
    def send(held: list) -> str | None:
        """Put every held output, in order, and empty the list; the key of the first put
        that failed (the rest are still put), or None."""
        failed = None
        for key, pub, payload, attachment in held:
            try:
                pub.put(payload, attachment=attachment)
            except Exception:
                failed = failed or key
        held.clear()
        return failed


HELD_PUTS = HeldPuts()


class TypedPublisher(Generic[M]):
    """A Struct publisher on a native key; ``mirrors`` get the same Struct (the ROS 2 topic of
    the same data, when ros2.format is on), so a service publishes once.

    Nothing is encoded while no subscriber matches the key (Zenoh's matching listener keeps a
    flag): a tf nobody listens to costs no encode and no put. With a ``bus`` (components in one
    process) the Struct is handed to the components that subscribe to the key, in this thread,
    and Zenoh carries it only to other processes."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        msg_type: type[M],
        mirrors=(),
        bus: LocalBus | None = None,
        latched: bool = False,
        source: str = "",
    ):
        """``source``: the publishing instance's id, sent as the attachment of every sample, so
        a subscriber knows which instance (not which pid) a sample comes from. ``latched``
        outputs never drop under congestion (see PUBLISHER_OPTIONS)."""
        self.key = key
        self.codec = Codec(msg_type)
        self.mirrors = list(mirrors)
        self.bus = bus
        self._attachment = source.encode() if source else None
        self.source = source or None
        options = dict(LATCHED_PUBLISHER_OPTIONS if latched else PUBLISHER_OPTIONS)
        if bus is not None:  # the components of this process get it from the bus, not twice
            options["allowed_destination"] = zenoh.Locality.REMOTE
        self._pub = session.declare_publisher(
            key, encoding=zenoh.Encoding(self.codec.encoding), **options
        )
        #: a latched output's last payload, put again whenever a subscriber comes to match (a
        #: transient-local publisher's late joiners): tf_tree's statics, put once at its start
        #: before its session knew of any subscriber, were never sent, and a listener started
        #: before tf_tree never had a map frame
        self._is_latched, self._latched = latched, None
        self._matching = SubscriberMatch(self._pub, self._put_latched if latched else None)

    def put(self, msg: M) -> None:
        if self.bus is not None:
            self.bus.deliver(self.key, msg, self.source)
        for mirror in self.mirrors:  # with ros2.format on, the ROS topic is what users read
            mirror.put(msg)
        if self._is_latched:
            self._latched = payload = self.codec.encode(msg)
            if self._matching:
                self._pub.put(payload, attachment=self._attachment)
        elif self._matching:
            held = HELD_PUTS.held if self.bus is None else None
            if held is None:
                self._pub.put(self.codec.encode(msg), attachment=self._attachment)
            else:  # a batch round's output: put after the round's handling (Node._work_off)
                held.append((self.key, self._pub, self.codec.encode(msg), self._attachment))
                if len(held) >= HeldPuts.MAX:  # a failure is the round's, said at its end
                    HELD_PUTS.failed = HELD_PUTS.failed or HeldPuts.send(held)

    def _put_latched(self) -> None:
        """On Zenoh's thread (the matching listener): a latched put may BLOCK on a full link,
        so it is handed to a thread of its own (a rare event: a subscriber that appears)."""
        payload = self._latched
        if payload is not None:
            threading.Thread(
                target=self._put_quietly, args=(payload,), name="latched put", daemon=True
            ).start()

    def _put_quietly(self, payload: bytes) -> None:
        with contextlib.suppress(Exception):  # undeclared while stopping
            self._pub.put(payload, attachment=self._attachment)

    def has_subscribers(self) -> bool:
        """Whether any subscriber matches this key (Zenoh's matching status)."""
        return bool(self._matching)

    def undeclare(self) -> None:
        self._matching.undeclare()
        self._pub.undeclare()


class LocalBus:
    """Components in one process (``python -m services.container``, like a ROS 2 component
    container with intra-process communication): a Struct one of them publishes is handed to
    the others that subscribe to the same key, with no encode, no decode, no router hop and no
    wake-up of another thread. Samples from other processes come through one Zenoh subscriber
    per key (decoded once, whoever of the components subscribes). Keys are matched exactly."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self.handlers: dict[str, list[tuple[Node, Callable, bool]]] = {}
        self.types: dict[str, type] = {}
        self.entities: list = []
        self._local = threading.local()

    def deliver(self, key: str, msg, source: str | None = None) -> None:
        """Hand ``msg`` to every component subscribed to ``key``. What a handler publishes is
        delivered after the message it is handling has reached every component (breadth
        first), so each sees its inputs in the order separate processes would: a wheel sample
        reaches joint_states before the odom computed from it."""
        queue = getattr(self._local, "queue", None)
        if queue is not None:  # inside a delivery in this thread: after the current one
            queue.append((key, msg, source))
            return
        queue = self._local.queue = collections.deque([(key, msg, source)])
        try:
            while queue:
                key, msg, source = queue.popleft()
                for node, handler, with_source in self.handlers.get(key, ()):
                    arg = (msg, source) if with_source else msg
                    node.call_handler(handler, arg, key, count=f"received {key}")
        finally:
            self._local.queue = None

    def subscribe(
        self, node: Node, key: str, msg_type: type, handler: Callable, with_source: bool = False
    ) -> None:
        known = self.types.get(key)
        if known is not None and known is not msg_type:
            raise ValueError(f"{key}: subscribed as {known.ros_type} and {msg_type.ros_type}")
        self.handlers.setdefault(key, []).append((node, handler, with_source))
        if known is not None:
            return
        self.types[key] = msg_type
        decode = node.sample_decoder(msg_type)
        subscribers = self.handlers[key]

        def decoded(sample: zenoh.Sample) -> tuple | None:
            msg = decode(sample, subscribers[0][0])
            return None if msg is None else (msg, source_of(sample))

        def on_decoded(pair: tuple) -> None:
            self.deliver(key, *pair)

        sub = node.subscribe_decoded(key, decoded, on_decoded, allowed_origin=zenoh.Locality.REMOTE)
        if sub is not None:
            self.entities.append(sub)

    def close(self) -> None:
        for entity in reversed(self.entities):
            with contextlib.suppress(Exception):
                entity.undeclare()
        self.entities.clear()


class Node:
    """One running service."""

    def __init__(
        self,
        service: str,
        settings: Settings,
        session: zenoh.Session | None = None,
        sections: Sequence[str] | None = None,
        bus: LocalBus | None = None,
    ):
        """``sections``: what the service reads (its --help and ``odos param list`` show only
        those); None: every section. ``session`` and ``bus``: shared by the components of one
        process (then the session is closed by whoever opened it, not by this node)."""
        die_with_parent()
        setup_logging()
        self.bus = bus
        self.owns_session = bus is None  # a container's components share one
        self.service = service
        self.settings = settings
        self.sections = sections
        self.keys = Keys(settings.ns)
        self.log = logging.getLogger(f"odos.{service}")
        #: written only under ``lock`` (Zenoh calls back on several threads)
        self.counters: Counter[str] = Counter()
        #: a fleet's events counted per robot too (count_robot): each robot's info row shows its own
        self.robot_counters: dict[str, Counter[str]] = {}
        #: one message at a time reaches the core, and every counter and warning is taken under
        #: it; reentrant, since a handler holding it rejects and counts too
        self.lock = threading.RLock()
        self.stop_event = threading.Event()
        self.started = time.time()
        self._started_monotonic = time.monotonic()
        self._warned: dict[str, list] = {}
        self._refusal_names: dict[tuple[str, type], tuple[str, str]] = {}
        #: the refusal counters known, per robot served ("" for keys of no robot it serves)
        self._refusal_kinds: dict[str, set[str]] = {}
        self._busy_since: float | None = None
        self.endpoints: dict[str, dict[str, str]] = {
            "publishes": {},
            "subscribes": {},
            "serves": {},
        }
        self.session = session or open_session(
            settings.zenoh, timestamping=settings.ros2.format != "off", ns=settings.ns
        )
        #: this instance's identity: its Zenoh session id, unique across restarts and hosts
        #: (a pid is not: every container is pid 1); the last chunk of its liveliness and info
        #: keys, and the attachment of every sample it publishes (the components of one
        #: container share it; their service names tell them apart)
        self.instance = str(self.session.info.zid())
        #: the process's name for its health file: the service, or "container" for components
        self.process = service
        self._entities: list = []
        self._closers: list[Callable[[], None]] = []
        self._checked_unique: set[str] = set()
        self._ros2_links: dict = {}
        self._ros2_ids = itertools.count(0)
        self.namespaces = [settings.ns]
        #: s; > 0: subscriptions made from now on are batched (see batched_subscriber)
        self.batch_period = 0.0
        self._batch: list[tuple[str, Callable, Callable, int]] = []
        self._batch_period = 0.0
        self._batch_thread: threading.Thread | None = None

    @property
    def namespaces(self) -> list[str]:
        """The robots this node serves (a fleet's localisation.namespaces, set by its setup),
        each announced with a liveliness token."""
        return self._namespaces

    @namespaces.setter
    def namespaces(self, names: list[str]) -> None:
        self._namespaces = list(names)
        self._served = frozenset(names)  # the refusal path's lookup, kept with the list

    # --- entities ---------------------------------------------------------------------------

    def publisher(
        self,
        key: str,
        msg_type: type[M],
        ros2_topic: str = "",
        settings: Settings | None = None,
        latched: bool = False,
    ) -> TypedPublisher[M]:
        """A native publisher; with ``ros2_topic`` (a field of odos.ros2.Ros2Topics: odom, tf,
        ...) and ros2.format on, it also publishes on that ROS 2 topic of ``settings``' robot.
        ``latched`` outputs never drop under congestion (see PUBLISHER_OPTIONS)."""
        link = self.ros2(settings or self.settings) if ros2_topic else None
        mirrors = [link.publisher(getattr(link.topics, ros2_topic))] if link else []
        pub = TypedPublisher(
            self.session,
            key,
            msg_type,
            mirrors,
            self.bus,
            latched=latched,
            source=self.instance,
        )
        self._entities.append(pub)
        self.endpoints["publishes"][key] = msg_type.ros_type
        return pub

    def on_close(self, closer: Callable[[], None]) -> None:
        """Call ``closer`` when the node closes (before its session does)."""
        self._closers.append(closer)

    def keep(self, entity) -> None:
        """Undeclare ``entity`` (a subscriber, a token, ...) when the node closes."""
        self._entities.append(entity)

    def ros2(self, settings: Settings | None = None):
        """This service's ROS 2 node for the robot of ``settings`` (None when ros2.format is
        off); one per robot namespace."""
        settings = settings or self.settings
        if settings.ros2.format == "off":
            return None
        if settings.ns not in self._ros2_links:
            from .ros2 import Ros2Link

            self._ros2_links[settings.ns] = Ros2Link(self, settings)
        return self._ros2_links[settings.ns]

    def next_ros2_id(self) -> int:
        """Node and entity ids of this session's ROS 2 graph entities (one counter, as rmw)."""
        return next(self._ros2_ids)

    def subscribe(
        self,
        key: str,
        msg_type: type[M],
        handler: Callable[[M], None],
        with_source: bool = False,
    ) -> None:
        """``with_source``: the handler gets (msg, source), source being the publishing odos
        instance's id from the sample's attachment, or None for a sample odos did not publish
        (no attachment, or one of another shape: never trusted as an identity)."""
        self.endpoints["subscribes"][key] = msg_type.ros_type
        if self.bus is not None:
            self.bus.subscribe(self, key, msg_type, handler, with_source)
            return
        decode = self.sample_decoder(msg_type)
        received = f"received {key}"
        call = self._call

        def decoded(sample: zenoh.Sample):
            """The handler's argument, or None once the sample is refused."""
            msg = decode(sample, self)
            if msg is None or not with_source:
                return msg
            return msg, source_of(sample)

        def on_decoded(arg) -> None:
            call(handler, arg, key, count=received)

        sub = self.subscribe_decoded(key, decoded, on_decoded)
        if sub is not None:
            self._entities.append(sub)

    def subscribe_decoded(
        self, key: str, decoded: Callable, on_decoded: Callable, **options
    ) -> zenoh.Subscriber | None:
        """The one shape of a subscription: ``decoded(sample)`` gives the handler's argument
        (None: refused), ``on_decoded(arg)`` handles it. In a fleet process (batch_period) the
        node's batch thread takes the key, decoding as it takes each sample (see
        _drain_batches), and None is returned (the node keeps the subscriber); else a Zenoh
        callback per sample, the subscriber returned for its owner to keep."""
        if self.batch_period > 0:
            self.batched_subscriber(
                key,
                profiled_callback(on_decoded),
                self.batch_period,
                prepare=profiled_callback(decoded),
                **options,
            )
            return None

        def on_sample(sample: zenoh.Sample) -> None:
            arg = decoded(sample)
            if arg is not None:
                on_decoded(arg)

        return self.session.declare_subscriber(key, profiled_callback(on_sample), **options)

    #: Samples a batched subscription holds (0.32 s of a 100 Hz robot) before Zenoh's receive
    #: task waits for room (what a slow callback does too: the transport's backpressure, then
    #: the publisher's DROP); a round takes at most this many of a key. A bound on the backlog:
    #: a process that falls further behind than localisation.clock_tolerance (1 s) would refuse
    #: what it queued as off the stream's clock (seen with 256: 2.6 s behind under overload).
    #: A FIFO, not a ring of the newest: a ring of 32 lost 68 of a 100-sample burst after a
    #: Wi-Fi stall (with speeds, 0.82 m of 1.00 m driven) where the FIFO held it in the
    #: transport; the price is that one robot's flood holds up its process's other robots.
    BATCH_QUEUE = 32

    #: s; how long close() waits for the batch thread and for a running handler to finish
    CLOSE_WAIT_S = 2.0

    #: Samples a batched copy off the critical path holds a key (encoder_bridge's of the robot's
    #: wheel topics): a full channel stops the session's receive task, and with it every other
    #: subscription and query of the process (cmd_vel seconds late at 1 kHz with 32 and 50 ms);
    #: 0.05 s at 20 kHz fits
    COPY_QUEUE = 1024

    #: s; the batch thread rests at least this long between rounds, so a tiny period (or being
    #: behind) never turns it into a loop that takes a core with nothing to do
    MIN_BATCH_REST_S = 0.0005

    def batched_subscriber(
        self,
        key: str,
        on_sample: Callable,
        period: float,
        capacity: int = BATCH_QUEUE,
        prepare: Callable | None = None,
        **options,
    ) -> None:
        """Zenoh queues ``key``'s samples (a FIFO channel, no Python per sample on its receive
        task); one thread of this node takes up to ``capacity`` queued samples of each batched
        key in turn, every ``period`` (s). In a fleet process the Python of consecutive
        samples then runs warm instead of one cold wake-up per sample (bench.scale
        --compare-batching: less CPU per sample), for at most ``period`` more latency; a copy
        off the critical path (encoder_bridge's of the robot's wheel pairs) runs at other
        moments than the odometry. Samples of one key keep their order. One period per node.
        ``prepare(sample)``, when given, runs as the round takes the sample (its decode: more
        of Zenoh's calls together, see _drain_batches); ``on_sample`` then gets what it
        returned, and nothing for a None (a refused sample)."""
        if self._batch and period != self._batch_period:
            raise ValueError(
                f"{key}: batched every {period:g} s, but this node drains every "
                f"{self._batch_period:g} s"
            )
        sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(capacity), **options)
        self._entities.append(sub)
        if not self._batch:
            self._batch_period = period
            self._batch_thread = threading.Thread(
                target=self._drain_batches, name="batches", daemon=True
            )
            self._batch_thread.start()
        self._batch.append((key, sub.try_recv, on_sample, capacity, prepare))

    def _drain_batches(self) -> None:
        period = self._batch_period
        due = time.monotonic()
        while not self.stop_event.is_set():
            due += period
            left = due - time.monotonic()
            if left > self.MIN_BATCH_REST_S:
                time.sleep(left)
            else:  # behind (a burst, a stolen core): on at once, and no catching up later
                time.sleep(self.MIN_BATCH_REST_S)
                due = time.monotonic()
            # A round in three phases, each of them warm in the caches: every key's queued
            # samples taken (Zenoh's Rust), then handled (the odometry's Python), then their
            # outputs put (Rust again). Interleaved, each phase found the caches full of the
            # other's code: 183-188 us of a fleet process's CPU per sample against 136-145
            # with the phases (50 robots in 2 processes, bench.scale; see HeldPuts).
            taken: list[tuple[str, Callable, Any]] = []
            for key, try_recv, on_sample, capacity, prepare in list(self._batch):
                try:
                    for _ in range(capacity):  # a key refilled as fast as it drains waits
                        # a stop ends the round: nothing queued is handled after close()
                        if self.stop_event.is_set() or (sample := try_recv()) is None:
                            break
                        if prepare is None:
                            taken.append((key, on_sample, sample))
                        elif (arg := prepare(sample)) is not None:
                            taken.append((key, on_sample, arg))
                except Exception:  # a closed subscriber while stopping; never a dead thread
                    if self.stop_event.is_set():
                        return
                    self._batch_error(key)
            if not self._work_off(taken):
                return

    def _work_off(self, taken: list[tuple[str, Callable, Any]]) -> bool:
        """Handle a round's samples with their outputs held (HeldPuts), then put them; False
        once the node stops (nothing more is handled after close())."""
        if not taken:
            return True
        # no other handler between an output and its put (see HeldPuts); a container's
        # components hold nothing (their publishers have a bus) and take their own locks,
        # one at a time as before: one lock held across them could deadlock against a
        # component's callback that delivers to this one
        round_lock = self.lock if self.bus is None else contextlib.nullcontext()
        with round_lock:
            held = HELD_PUTS.begin()
            try:
                for key, on_sample, arg in taken:
                    if self.stop_event.is_set():
                        return False
                    try:
                        on_sample(arg)
                    except Exception:  # outside the handler's own guard (Node._call)
                        if self.stop_event.is_set():
                            return False
                        self._batch_error(key)
            finally:
                failed_at_max = HELD_PUTS.end()  # one sent while the round went on: earlier
                failed = HeldPuts.send(held)
                failed = failed_at_max or failed
        if failed is not None:  # a publisher that could not put: undeclared while stopping
            if self.stop_event.is_set():
                return False
            self._batch_error(failed, "a held output could not be put")
        return True

    def _batch_error(self, key: str, reason: str = "") -> None:
        """Counted; with ``reason`` one line, else (an exception being handled) its trace."""
        with self.lock:
            self.counters["handler errors"] += 1
        if reason:
            self.log.error("batched samples of %s: %s", key, reason)
        else:
            self.log.exception("batched samples of %s", key)

    @staticmethod
    def sample_decoder(msg_type: type[M]) -> Callable[[zenoh.Sample, Node], M | None]:
        """``decode(sample, node)``: the sample's Struct, or None once ``node`` has rejected
        it (a wrong type named by its encoding, bytes that are not the type). A refusal costs
        about what msgspec's own check does: the reason (field, value) is worked out only
        for the lines the log limiter lets through (see Node.refuse)."""
        codec = Codec(msg_type)
        try_decode = codec.try_decode
        wanted = codec.encoding

        def decode(sample: zenoh.Sample, node: Node) -> M | None:
            encoding = str(sample.encoding)
            if encoding != wanted:  # the usual case costs one string compare
                named = type_from_encoding(encoding)
                if named is not None and named is not msg_type:
                    node.reject(
                        str(sample.key_expr),
                        str(
                            DecodeError(
                                msg_type.ros_type, f"wrong type: the sample is a {named.ros_type}"
                            )
                        ),
                    )
                    return None
            payload = sample.payload.to_bytes()
            msg = try_decode(payload)
            if msg is None:
                node.refuse(str(sample.key_expr), codec, payload)
            return msg

        return decode

    def relay(
        self,
        key: str,
        compute: Callable,
        publish: Callable,
        refused: tuple[type[Exception], ...] = (ValueError,),
        warnings: list[str] | None = None,
    ) -> Callable:
        """The shape of a thin service handler: the core computes the output of one message; an
        input the core refuses is rejected under ``key``; the core's warnings go through the
        rate limit; a result (not None) is published."""

        def handler(msg) -> None:
            try:
                out = compute(msg)
            except refused as exc:
                self.reject(key, str(exc))
                return
            if warnings:
                for text in warnings:
                    self.warn_limited(text.split(" (")[0], text)
                warnings.clear()
            if out is not None:
                publish(out)

        return handler

    def queryable(
        self,
        key: str,
        handler: Callable[[zenoh.Query], None],
        answers: str = "",
        request: str = "",
    ) -> None:
        """``answers``: the ROS type of the replies, ``request`` that of a query's payload, if
        it takes one (for odos topic list / info)."""
        if not key.startswith("odos/"):
            self.endpoints["serves"][key] = answers
            if request:
                self.endpoints.setdefault("requests", {})[key] = request

        def on_query(query: zenoh.Query) -> None:
            self._call(handler, query, key)

        self._entities.append(self.session.declare_queryable(key, on_query))

    def serve_live_parameters(self, key: str) -> None:
        """``key?key=K;value=V`` (``odos param set``): one of this service's live parameters
        (odos.config.LIVE_PARAMETERS) validated like a file's value, then set on the section
        object the service's loop reads; every other key is refused with the reason."""
        from ..config import ConfigError, not_live_reason, with_value

        def on_query(query: zenoh.Query) -> None:
            params = query_parameters(query)
            name, text = params.get("key", ""), params.get("value", "")
            try:
                if str(query.key_expr) != key:  # get("**") must not change anything
                    raise ConfigError(f"a query for {str(query.key_expr)!r}, not {key}")
                reason = not_live_reason(self.service, name)
                if reason:
                    raise ConfigError(reason)
                changed = with_value(self.settings, name, text)
            except ConfigError as exc:
                self.reject(key, str(exc))
                query.reply_err(str(exc))
                return
            section, field_name = name.split(".")
            value = getattr(getattr(changed, section), field_name)
            setattr(getattr(self.settings, section), field_name, value)
            self.counters["parameters set"] += 1
            self.log.info("parameter %s set to %r (odos param set)", name, value)
            query.reply(key, json.dumps({name: value}))

        self.queryable(key, on_query, answers="application/json")

    def call_handler(self, handler, arg, key: str, count: str = "") -> None:
        """Run a handler under the node's lock (adding one to the counter ``count``, if given);
        a bug in it is logged and counted, never fatal."""
        self._call(handler, arg, key, count)

    def _call(self, handler, arg, key: str, count: str = "") -> None:
        try:
            with self.lock:
                if self.stop_event.is_set():  # stopping: its publishers are going away
                    return
                if count:
                    self.counters[count] += 1
                self._busy_since = time.monotonic()
                try:
                    handler(arg)
                finally:
                    self._busy_since = None
        except Exception:  # a bug in a handler must not kill the service: log it, count it
            with self.lock:
                self.counters["handler errors"] += 1
            self.log.exception("handler for %s failed", key)

    def reject(self, key: str, reason: str) -> None:
        """Count one bad input under its reason (``rejected <key>: <kind>``) and log it through
        the rate limit: the first of each reason at once, then at most one line per reason every
        LOG_INTERVAL_S with the count since. Values are cut to a few dozen characters."""
        kind = reason_kind(reason)
        with self.lock:  # also called from Zenoh threads outside any handler
            counter, limited = self._refusal_kind(key, kind)
            self.counters["rejected"] += 1
            self.counters[counter] += 1
            self._warn_limited(limited, f"rejected input on {key}: {shorten(reason, 300)}")

    def _refusal_kind(self, key: str, kind: str) -> tuple[str, str]:
        """The counter and the log limiter's reason of a refusal (under the node's lock):
        ``rejected <key>: <kind>``, or ``... other reasons`` once MAX_REFUSAL_KINDS per robot
        served are known."""
        counter = f"rejected {key}: {kind}"
        ns = key.rsplit("/", 1)[0] if "/" in key else ""
        known = self._refusal_kinds.setdefault(ns if ns in self._served else "", set())
        if counter not in known:
            if len(known) >= MAX_REFUSAL_KINDS:
                return f"rejected {key}: other reasons", f"{key} other reasons"
            known.add(counter)
        return counter, f"{key} {kind}"

    def refuse(self, key: str, codec: Codec, payload: bytes) -> None:
        """Reject ``payload``, which ``codec`` cannot decode, exactly as ``reject`` would with
        the DecodeError's text (same counters, same log lines), but at O(1) cost with no string
        built while the limiter holds the line back: the counter names depend only on the key
        and the type (a DecodeError's kind is its type's name), and the reason (which field,
        which value: a second decode) is made only for a line that is logged."""
        names = self._refusal_names.get((key, codec.msg_type))
        if names is None:
            kind = reason_kind(f"{codec.msg_type.ros_type}: ")
            with self.lock:
                names = self._refusal_kind(key, kind)
            if len(self._refusal_names) > 1024:  # keys are bounded too (a stranger picks them)
                self._refusal_names.clear()
            self._refusal_names[(key, codec.msg_type)] = names
        counter, limited = names
        with self.lock:
            counters = self.counters
            counters["rejected"] += 1
            counters[counter] += 1
            seen = self._warned.get(limited)
            if seen is not None and time.monotonic() - seen[0] < LOG_INTERVAL_S:
                seen[1] += 1  # what _warn_limited counts for a line it holds back
                return
            try:
                codec.decode(payload)
                reason = f"{codec.msg_type.ros_type}: undecodable payload"  # not reached
            except DecodeError as exc:
                reason = str(exc)
            self._warn_limited(limited, f"rejected input on {key}: {shorten(reason, 300)}")

    def count(self, name: str, n: int = 1) -> None:
        """Add to a counter from any thread."""
        with self.lock:
            self.counters[name] += n

    def warn_limited(self, reason: str, text: str) -> None:
        """A warning that a flood cannot turn into a flood of log lines."""
        with self.lock:
            self._warn_limited(reason, text)

    def _warn_limited(self, reason: str, text: str) -> None:
        now = time.monotonic()
        seen = self._warned.get(reason)
        if seen is None:
            self._warned[reason] = [now, 0]
            self.log.warning("%s", text)
            return
        seen[1] += 1
        if now - seen[0] >= LOG_INTERVAL_S:
            self.log.warning("%s (%d more like it in %.0f s)", text, seen[1], now - seen[0])
            self._warned[reason] = [now, 0]
        if len(self._warned) > 1024:  # reasons are bounded too (a stranger picks the keys):
            # forget the quiet ones only, so a reason still flooding keeps its limit
            self._warned = {r: v for r, v in self._warned.items() if now - v[0] < LOG_INTERVAL_S}

    def count_robot(self, ns: str, name: str, n: int = 1) -> None:
        """An event of robot ``ns`` (a gap, a reset, its state restored), from any thread: in
        the process's counters and in the robot's own, which its row of a fleet shows
        (``info``)."""
        with self.lock:
            self.counters[name] += n
            self.robot_counters.setdefault(ns, Counter())[name] += n

    def info(self, ns: str | None = None) -> NodeInfo:
        """What this node says of itself on ``ns``'s info key (default: its own namespace). A
        fleet's localisation answers on each robot's key with that robot's ns: a reader
        (`odos nodes`, the uniqueness check) takes an answer only for the key it came from. Its
        parameters say that ns, and its counters leave out those of the process's other robots
        (``received r3/wheels`` is not r5's), and its ``rejected`` is the sum of the refusal
        kinds it shows; the events counted per robot (``count_robot``: gaps, resets) are its own."""
        busy = self._busy_since
        with self.lock:
            counters = dict(self.counters)
            robot = dict(self.robot_counters.get(ns, ()))
            per_robot = set().union(*self.robot_counters.values())
        settings = self.settings
        if ns is not None and ns != settings.ns:
            settings = msgspec.structs.replace(settings, ns=ns)
        if ns is not None and len(self.namespaces) > 1:
            others = self._served - {ns}
            counters = {k: v for k, v in counters.items() if _counter_ns(k) not in others}
            if "rejected" in counters:  # the sum of the kinds this robot's row shows: the
                # process's total on every row read as each robot's (a tester's: robot1 showed
                # robot2's 3,989)
                counters["rejected"] = sum(
                    v for k, v in counters.items() if k.startswith("rejected ")
                )
                if not counters["rejected"]:  # as a process that refused nothing: no counter
                    del counters["rejected"]  # (a row of 0 beside rows of none)
            for name in per_robot:  # its own gaps, resets, ...: never another robot's
                if robot.get(name):
                    counters[name] = robot[name]
                else:
                    counters.pop(name, None)
        return NodeInfo(
            instance=self.instance,
            service=self.service,
            ns=settings.ns,
            host=socket.gethostname(),
            pid=os.getpid(),
            version=__version__,
            started=self.started,
            counters=counters,
            parameters=(
                msgspec.to_builtins(settings)
                if self.sections is None
                else declared_parameters(settings, self.sections)
            ),
            busy_s=0.0 if busy is None else time.monotonic() - busy,
            endpoints=self.endpoints,
            uptime_s=time.monotonic() - self._started_monotonic,
        )

    # --- lifetime ---------------------------------------------------------------------------

    def run(self, loop: Callable[[threading.Event], None] | None = None) -> int:
        """Announce the service, run until SIGTERM/SIGINT (or ``loop`` returns), then close."""
        return run_nodes([self], loop)

    def announce(self) -> list:
        """The info queryable and liveliness token of every namespace this node serves."""
        info_codec = Codec(NodeInfo)
        tokens = []
        for ns in self.namespaces:
            # the reply names this service's own key, not the query's `odos/info/**`: a
            # secured router lets a service reply only on its own keys
            own = info_key(ns, self.service, self.instance)
            self.queryable(
                own,
                lambda q, own=own, ns=ns: q.reply(
                    own,
                    info_codec.encode(self.info(ns)),
                    encoding=zenoh.Encoding(info_codec.encoding),
                ),
            )
            tokens.append(
                self.session.liveliness().declare_token(
                    liveliness_key(ns, self.service, self.instance)
                )
            )
        # what this session connects to: a router's own router.connect (other routers it
        # joins), a service's zenoh.connect (its router)
        router = self.service == "router"
        connect = self.settings.router.connect if router else self.settings.zenoh.connect
        self.log.info(
            "%s up (ns %s, instance %s, pid %d, connect %s)",
            self.service,
            ",".join(self.namespaces),
            self.instance,
            os.getpid(),
            ",".join(connect) or "none",
        )
        return tokens

    def unique(self, namespaces) -> bool:
        """Whether no other live instance of this service (a token whose session answers info)
        serves one of ``namespaces``; if one does, says so in one line. Checked once per ns, in
        one query for all of them. Routers are exempt: a robot's router joined to the unit's
        (router.connect) is a second router of the same system by design, and sees the other's
        token."""
        if self.service == "router":
            return True
        wanted = [ns for ns in namespaces if ns not in self._checked_unique]
        if not wanted:
            return True
        others = answering(self.session, wanted, self.service)
        other = next((n for n in others if n.instance != self.instance), None)
        if other is not None:
            self.log.error(
                "%s: another %s (instance %s, pid %d on %s) already serves ns %s; "
                "refusing to start a second one",
                self.service,
                self.service,
                other.instance,
                other.pid,
                other.host,
                other.ns,
            )
            return False
        self._checked_unique.update(wanted)
        return True

    #: A handler running longer than this makes the service unhealthy (the health file ages).
    STUCK_S = 5.0

    @property
    def health_path(self) -> str:
        """This process's own health file (see health_path), named by the first namespace it
        serves: each localisation process or container of a fleet (its own robots of
        localisation.namespaces) has its own, so one that hangs is not hidden by the others."""
        return health_path(self.settings.health_file, self.namespaces[0], self.process)

    def _keep_health_file(self) -> None:
        """Rewrite this process's health file every second while no handler is stuck: a
        healthcheck (or `odos up`) reads its age with a shell (no new Python, no Zenoh session:
        cheap on a Jetson), and a foreign liveliness token cannot make a dead service look
        alive. A stopped process (SIGSTOP) stops rewriting it, so its age tells."""
        path = self.health_path
        while True:
            busy = self._busy_since
            if busy is None or time.monotonic() - busy <= self.STUCK_S:
                try:
                    with open(path, "w") as fh:
                        fh.write(
                            f"{self.service} {os.getpid()} {self.instance} {time.time():.3f}\n"
                        )
                except OSError as exc:
                    self.warn_limited("health_file", f"health_file {path}: {exc.strerror}")
            if self.stop_event.wait(1.0):
                break
        with contextlib.suppress(OSError):
            os.remove(path)

    def close(self) -> None:
        self.stop_event.set()
        batches = self._batch_thread
        if batches is not None and batches is not threading.current_thread():
            batches.join(self.CLOSE_WAIT_S)  # its last sample handled before anything goes
        # the handler running now (on a Zenoh thread) ends before its publishers go; any later
        # one sees the stop and returns. Released at once: an undeclare may wait for a callback
        # that waits for this lock. A handler stuck longer is left (the health file says it)
        if self.lock.acquire(timeout=self.CLOSE_WAIT_S):
            self.lock.release()
        for closer in reversed(self._closers):
            try:
                closer()
            except Exception:  # one failing closer must not keep the session open
                self.log.exception("closing")
        self._closers.clear()
        for link in self._ros2_links.values():
            self._entities.extend(link.entities)
        self._ros2_links.clear()
        for entity in reversed(self._entities):
            with contextlib.suppress(Exception):
                entity.undeclare()
        self._entities.clear()
        if self.owns_session and not self.session.is_closed():
            self.session.close()


def run_nodes(
    nodes: list[Node],
    loop: Callable[[threading.Event], None] | None = None,
    process: str | None = None,
) -> int:
    """Run the nodes of one process (one service, or the components of a container) until
    SIGTERM/SIGINT or ``loop`` returns: announce each, keep the health file (the first node's
    settings), then undeclare and close them all."""
    first = nodes[0]
    first.process = process or first.service  # names the process's one health file
    stop = first.stop_event
    stop_on_signals(stop)  # SIGTERM, SIGINT; the handler itself takes no lock
    if not all(node.unique(node.namespaces) for node in nodes):
        for node in reversed(nodes):
            node.close()
        return 2
    tokens = [token for node in nodes for token in node.announce()]
    if first.settings.health_file:
        threading.Thread(target=first._keep_health_file, name="health", daemon=True).start()
    try:
        if loop is not None:
            loop(stop)
        else:
            while not stop.wait(0.5):
                pass
    finally:
        for token in tokens:
            token.undeclare()
        for node in reversed(nodes):
            node.close()
    for node in nodes:
        node.log.info("%s stopped: %s", node.service, dict(node.counters))
    if (profile := callback_profile()) is not None:
        profile.dump()
    return 0


def health_path(health_file: str, ns: str, service: str) -> str:
    """The health file of one process: ``<health_file>.<ns>.<service>`` ('/' in ns as '_'), ns
    the first namespace the process serves (a fleet's processes: their first robot), so several
    processes given one health_file (`-p health_file=F`, one TOML for all) never share a file
    that any one of them keeps fresh. Empty when health_file is empty."""
    if not health_file:
        return ""
    return f"{health_file}.{ns.replace('/', '_')}.{service}"


#: the processes that serve the robots of localisation.namespaces (see process_health_path)
FLEET_AWARE = ("localisation", "container")


def _counter_ns(counter: str) -> str | None:
    """The namespace a counter names (``received r3/wheels``, ``rejected r3/wheels: why``:
    r3), or None for a process-wide one (``rejected``, ``gaps``)."""
    words = counter.split(" ", 2)
    if len(words) < 2 or "/" not in words[1]:
        return None
    return words[1].rstrip(":").rsplit("/", 1)[0]


def served_namespaces(settings: Settings, process: str) -> list[str]:
    """The robots a process (a service's name, or "container") started with ``settings``
    serves: a localisation's or container's localisation.namespaces (a fleet), else ns."""
    robots = settings.localisation.robots if process in FLEET_AWARE else []
    return list(robots or [settings.ns])


def process_health_path(settings: Settings, process: str) -> str:
    """The health file a process (a service's name, or "container") started with ``settings``
    keeps (Node.health_path, told beforehand: `odos up`, a compose healthcheck's check): a
    localisation or container serving localisation.namespaces names it by its first robot."""
    return health_path(settings.health_file, served_namespaces(settings, process)[0], process)


def answering(
    session: zenoh.Session, ns: str | Sequence[str], service: str = "*", timeout: float = 1.0
) -> list[NodeInfo]:
    """The instances of ``service`` in ``ns`` (one namespace, or several: a fleet) that are
    alive AND answer: a liveliness token of odos's shape whose session answers its info query
    with the same instance id. A token alone (a stranger's, a hung or unreachable process's)
    is not an instance. The liveliness queries of all the namespaces go out at once, and each
    instance is asked once, on the key of the first of them it serves: a hung process holding
    200 robots' tokens costs one info timeout, not 200."""
    wanted = [ns] if isinstance(ns, str) else list(ns)
    # every query sent before any answer is awaited: together they take one round trip. One
    # per namespace, as a secured identity may query only its own robots' tokens
    liveliness = session.liveliness()
    pending = [liveliness.get(liveliness_key(n, service, "*"), timeout=timeout) for n in wanted]
    found: dict[tuple[str, str], tuple[str, str, str]] = {}  # (service, instance) -> its key
    for n, replies in zip(wanted, pending, strict=True):
        for reply in replies:
            parsed = parse_instance_key(str(reply.ok.key_expr)) if reply.ok is not None else None
            if parsed is not None and parsed[0] == n:
                found.setdefault((parsed[1], parsed[2]), parsed)
    codec = Codec(NodeInfo)
    out = []
    for parsed in found.values():
        for r in session.get(info_key(*parsed), timeout=timeout):
            if r.ok is None:
                continue
            try:
                info = codec.decode(r.ok.payload.to_bytes())
            except DecodeError:
                continue
            if (info.ns, info.service, info.instance) == parsed:
                out.append(info)
                break
    return out


def source_of(sample: zenoh.Sample) -> str | None:
    """The odos instance that published ``sample`` (its attachment), or None."""
    att = sample.attachment
    if att is None:
        return None
    try:
        text = att.to_bytes()[:64].decode("ascii")
    except UnicodeDecodeError:
        return None
    return text if is_instance(text) else None


def query_parameters(query: zenoh.Query) -> dict[str, str]:
    """A query's selector parameters. Zenoh 1.x separates them with ';'; users (and the URL
    habit) write '&': both are accepted."""
    text = str(query.parameters)
    out = {}
    for part in text.replace("&", ";").split(";"):
        if part:
            key, _, value = part.partition("=")
            out[key.strip()] = value.strip()
    return out
