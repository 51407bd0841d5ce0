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
import itertools
import logging
import os
import re
import signal
import socket
import threading
import time
from collections import Counter
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

import msgspec
import zenoh

from schemas import Codec, Keys, NodeInfo, info_key, liveliness_key, type_from_encoding
from schemas.codec import DecodeError, shorten
from schemas.messages import _Msg

from .. import __version__
from ..config import Settings, declared_parameters
from .session import open_session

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

        def profiled(arg) -> None:
            prof = getattr(self._local, "prof", None)
            if prof is None:
                prof = self._local.prof = cProfile.Profile()
                self.profiles.append(prof)
            prof.enable()
            try:
                callback(arg)
            finally:
                prof.disable()

        return profiled

    def dump(self) -> None:
        import pstats

        if self.profiles:
            stats = pstats.Stats(*self.profiles)
            stats.dump_stats(self.path)


PROFILE = CallbackProfile(os.environ["ODOS_PROFILE"]) if os.environ.get("ODOS_PROFILE") else None


def _subscriber_callback(callback: Callable) -> Callable:
    return PROFILE.wrap(callback) if PROFILE is not None else callback


#: A repeated warning (same reason) is logged at most once per this many seconds.
LOG_INTERVAL_S = 10.0


def reason_kind(reason: str) -> str:
    """The reason of an error without its values: 'nav_msgs/msg/Odometry: field ...' stays
    'nav_msgs/msg/Odometry', 'gap of 0.7 s' becomes 'gap of N s'. Counters and the log limiter
    group by it, so a flood of different values still makes one reason."""
    head = reason.split(":")[0] if ":" in reason[:80] else reason
    return re.sub(r"(?<![A-Za-z_\d])[-+]?\d[\d.e+]*(?![\d-])", "N", head)[:80]


#: odos never drops what it produced: under congestion a put waits instead of dropping (Zenoh's
#: default for put is DROP). Odometry is cumulative and ROS users expect reliable odom and tf.
PUBLISHER_OPTIONS = {"congestion_control": zenoh.CongestionControl.BLOCK}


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
    ):
        self.key = key
        self.codec = Codec(msg_type)
        self.mirrors = list(mirrors)
        self.bus = bus
        options = dict(PUBLISHER_OPTIONS)
        if bus is not None:  # the components of this process get it from the bus, not twice
            options["allowed_destination"] = zenoh.Locality.REMOTE
        self._pub = session.declare_publisher(
            key, encoding=zenoh.Encoding(self.codec.encoding), **options
        )
        self._matching = [bool(self._status())]
        self._listener = self._pub.declare_matching_listener(self._on_matching)
        self._matching[0] = bool(self._status())  # a change before the listener existed

    def _status(self) -> bool:
        status = self._pub.matching_status
        return getattr(status, "matching", status)

    def _on_matching(self, status) -> None:
        self._matching[0] = bool(status.matching)

    def put(self, msg: M) -> None:
        if self.bus is not None:
            self.bus.deliver(self.key, msg)
        if self._matching[0]:
            self._pub.put(self.codec.encode(msg))
        for mirror in self.mirrors:
            mirror.put(msg)

    def has_subscribers(self) -> bool:
        """Whether any subscriber matches this key (Zenoh's matching status)."""
        return self._matching[0] or bool(self._status())

    def undeclare(self) -> None:
        with contextlib.suppress(Exception):
            self._listener.undeclare()
        self._pub.undeclare()


class LocalBus:
    """Components in one process (``python -m services.container``, like a ROS 2 component
    container with intra-process communication): a Struct one of them publishes is handed to
    the others that subscribe to the same key, with no encode, no decode, no router hop and no
    wake-up of another thread. Samples from other processes come through one Zenoh subscriber
    per key (decoded once, whoever of the components subscribes). Keys are matched exactly."""

    def __init__(self, session: zenoh.Session):
        self.session = session
        self.handlers: dict[str, list[tuple[Node, Callable]]] = {}
        self.types: dict[str, type] = {}
        self.entities: list = []
        self._local = threading.local()

    def deliver(self, key: str, msg) -> None:
        """Hand ``msg`` to every component subscribed to ``key``. What a handler publishes is
        delivered after the message it is handling has reached every component (breadth
        first), so each sees its inputs in the order separate processes would: a wheel sample
        reaches joint_states before the odom computed from it."""
        queue = getattr(self._local, "queue", None)
        if queue is not None:  # inside a delivery in this thread: after the current one
            queue.append((key, msg))
            return
        queue = self._local.queue = collections.deque([(key, msg)])
        try:
            while queue:
                key, msg = queue.popleft()
                for node, handler in self.handlers.get(key, ()):
                    node.counters[f"received {key}"] += 1
                    node.call_handler(handler, msg, key)
        finally:
            self._local.queue = None

    def subscribe(self, node: Node, key: str, msg_type: type, handler: Callable) -> None:
        known = self.types.get(key)
        if known is not None and known is not msg_type:
            raise ValueError(f"{key}: subscribed as {known.ros_type} and {msg_type.ros_type}")
        self.handlers.setdefault(key, []).append((node, handler))
        if known is not None:
            return
        self.types[key] = msg_type
        decode = node.sample_decoder(msg_type)
        subscribers = self.handlers[key]

        def on_sample(sample: zenoh.Sample) -> None:
            msg = decode(sample, subscribers[0][0])
            if msg is not None:
                self.deliver(key, msg)

        self.entities.append(
            self.session.declare_subscriber(
                key, _subscriber_callback(on_sample), allowed_origin=zenoh.Locality.REMOTE
            )
        )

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
        setup_logging()
        self.bus = bus
        self.owns_session = session is None
        self.service = service
        self.settings = settings
        self.sections = sections
        self.keys = Keys(settings.ns)
        self.log = logging.getLogger(f"odos.{service}")
        self.counters: Counter[str] = Counter()
        self.lock = threading.Lock()
        self.stop_event = threading.Event()
        self.started = time.time()
        self._warned: dict[str, list] = {}
        self._busy_since: float | None = None
        self.endpoints: dict[str, dict[str, str]] = {
            "publishes": {},
            "subscribes": {},
            "serves": {},
        }
        self.session = session or open_session(
            settings.zenoh, timestamping=settings.ros2.format != "off"
        )
        self._entities: list = []
        self._ros2_links: dict = {}
        self._ros2_ids = itertools.count(0)
        self.namespaces = [settings.ns]  # announced with a liveliness token each

    # --- entities ---------------------------------------------------------------------------

    def publisher(
        self, key: str, msg_type: type[M], ros2_topic: str = "", settings: Settings | None = None
    ) -> TypedPublisher[M]:
        """A native publisher; with ``ros2_topic`` (a field of odos.ros2.Ros2Topics: odom, tf,
        ...) and ros2.format on, it also publishes on that ROS 2 topic of ``settings``' robot."""
        link = self.ros2(settings or self.settings) if ros2_topic else None
        mirrors = [link.publisher(getattr(link.topics, ros2_topic))] if link else []
        pub = TypedPublisher(self.session, key, msg_type, mirrors, self.bus)
        self._entities.append(pub)
        self.endpoints["publishes"][key] = msg_type.ros_type
        return pub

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

    def subscribe(self, key: str, msg_type: type[M], handler: Callable[[M], None]) -> None:
        self.endpoints["subscribes"][key] = msg_type.ros_type
        if self.bus is not None:
            self.bus.subscribe(self, key, msg_type, handler)
            return
        decode = self.sample_decoder(msg_type)
        received = f"received {key}"
        counters = self.counters
        call = self._call

        def on_sample(sample: zenoh.Sample) -> None:
            msg = decode(sample, self)
            if msg is not None:
                counters[received] += 1
                call(handler, msg, key)

        self._entities.append(self.session.declare_subscriber(key, _subscriber_callback(on_sample)))

    @staticmethod
    def sample_decoder(msg_type: type[M]) -> Callable[[zenoh.Sample, Node], M | None]:
        """``decode(sample, node)``: the sample's Struct, or None once ``node`` has rejected
        it (a wrong type named by its encoding, bytes that are not the type)."""
        codec = Codec(msg_type)

        def decode(sample: zenoh.Sample, node: Node) -> M | None:
            try:
                encoding = str(sample.encoding)
                if encoding != codec.encoding:  # the usual case costs one string compare
                    named = type_from_encoding(encoding)
                    if named is not None and named is not msg_type:
                        raise DecodeError(
                            msg_type.ros_type, f"wrong type: the sample is a {named.ros_type}"
                        )
                return codec.decode(sample.payload.to_bytes())
            except DecodeError as exc:
                node.reject(str(sample.key_expr), str(exc))
                return None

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

    def call_handler(self, handler, arg, key: str) -> None:
        """Run a handler under the node's lock; a bug in it is logged and counted, never fatal."""
        self._call(handler, arg, key)

    def _call(self, handler, arg, key: str) -> None:
        try:
            with self.lock:
                self._busy_since = time.monotonic()
                try:
                    handler(arg)
                finally:
                    self._busy_since = None
        except Exception:  # a bug in a handler must not kill the service: log it, count it
            self.counters["handler errors"] += 1
            self.log.exception("handler for %s failed", key)

    def reject(self, key: str, reason: str) -> None:
        """Count one bad input under its reason (``rejected <key>: <kind>``) and log it through
        the rate limit: the first of each reason at once, then at most one line per reason every
        LOG_INTERVAL_S with the count since. Values are cut to a few dozen characters."""
        self.counters["rejected"] += 1
        kind = reason_kind(reason)
        self.counters[f"rejected {key}: {kind}"] += 1
        self.warn_limited(f"{key} {kind}", f"rejected input on {key}: {shorten(reason, 300)}")

    def warn_limited(self, reason: str, text: str) -> None:
        """A warning that a flood cannot turn into a flood of log lines."""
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
        if len(self._warned) > 1024:  # reasons are bounded too (a stranger picks the keys)
            self._warned.clear()

    def info(self) -> NodeInfo:
        busy = self._busy_since
        return NodeInfo(
            service=self.service,
            ns=self.settings.ns,
            host=socket.gethostname(),
            pid=os.getpid(),
            version=__version__,
            started=self.started,
            counters=dict(self.counters),
            parameters=(
                msgspec.to_builtins(self.settings)
                if self.sections is None
                else declared_parameters(self.settings, self.sections)
            ),
            busy_s=0.0 if busy is None else time.monotonic() - busy,
            endpoints=self.endpoints,
        )

    # --- lifetime ---------------------------------------------------------------------------

    def run(self, loop: Callable[[threading.Event], None] | None = None) -> int:
        """Announce the service, run until SIGTERM/SIGINT (or ``loop`` returns), then close."""
        return run_nodes([self], loop)

    def announce(self) -> list:
        """The info queryable and liveliness token of every namespace this node serves."""
        info_codec = Codec(NodeInfo)
        pid = os.getpid()
        tokens = []
        for ns in self.namespaces:
            # the reply names this service's own key, not the query's `odos/info/**`: a
            # secured router lets a service reply only on its own keys
            own = info_key(ns, self.service, pid)
            self.queryable(
                own,
                lambda q, own=own: q.reply(
                    own,
                    info_codec.encode(self.info()),
                    encoding=zenoh.Encoding(info_codec.encoding),
                ),
            )
            tokens.append(
                self.session.liveliness().declare_token(liveliness_key(ns, self.service, pid))
            )
        self.log.info(
            "%s up (ns %s, pid %d, connect %s)",
            self.service,
            ",".join(self.namespaces),
            pid,
            ",".join(self.settings.zenoh.connect),
        )
        return tokens

    #: A handler running longer than this makes the service unhealthy (the health file ages).
    STUCK_S = 5.0

    def _keep_health_file(self) -> None:
        """Touch settings.health_file every second while no handler is stuck: a healthcheck
        reads its age with a shell (no new Python, no Zenoh session: cheap on a Jetson), and a
        foreign liveliness token cannot make a dead service look alive."""
        path = self.settings.health_file
        while True:
            busy = self._busy_since
            if busy is None or time.monotonic() - busy <= self.STUCK_S:
                try:
                    with open(path, "w") as fh:
                        fh.write(f"{self.service} {os.getpid()} {time.time():.3f}\n")
                except OSError as exc:
                    self.warn_limited("health_file", f"health_file {path}: {exc.strerror}")
            if self.stop_event.wait(1.0):
                break
        with contextlib.suppress(OSError):
            os.remove(path)

    def close(self) -> None:
        self.stop_event.set()
        for link in self._ros2_links.values():
            self._entities.extend(link.entities)
        self._ros2_links.clear()
        for entity in reversed(self._entities):
            with contextlib.suppress(Exception):
                entity.undeclare()
        self._entities.clear()
        if self.owns_session and not self.session.is_closed():
            self.session.close()


def run_nodes(nodes: list[Node], loop: Callable[[threading.Event], None] | None = None) -> int:
    """Run the nodes of one process (one service, or the components of a container) until
    SIGTERM/SIGINT or ``loop`` returns: announce each, keep the health file (the first node's
    settings), then undeclare and close them all."""
    first = nodes[0]
    stop = first.stop_event
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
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
    if PROFILE is not None:
        PROFILE.dump()
    return 0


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
