"""The Zenoh side of ``odos view``'s page (odos/web holds the page, its server and its model):
subscribers whose callbacks only queue the raw sample, one thread that feeds the model, one
that asks for the nodes and the latched statics every few seconds, and set_pose as a query."""

from __future__ import annotations

import queue
import threading
import time

from schemas import Codec, Keys, Odometry

from ..runtime import alive
from ..web import LiveModel, WebServer
from .common import collect_nodes

NODES_EVERY_S = 2.0
STATICS_EVERY_S = 5.0


def may_set_pose(args) -> bool:
    """Plain Zenoh: anyone on the router may; secured: only the operator identity (the ACL
    refuses the monitor's query, so the page does not offer it)."""
    return not getattr(args, "secure", None) or getattr(args, "identity", "") == "operator"


def robot_outline(settings) -> dict:
    """The Puzzlebot's footprint around base_footprint (m): wheels on the axle at the origin,
    the caster behind."""
    k = settings.kinematics
    half = k.wheel_separation / 2 + 0.01
    return {"front": 0.06, "back": 0.16, "half_width": half, "wheel_radius": k.wheel_radius}


class WebFeed:
    """The page's Zenoh subscribers and its two worker threads."""

    def __init__(self, session, model: LiveModel, keys_of_user):
        self.session, self.model = session, model
        self.inbox: queue.Queue = queue.Queue(maxsize=20_000)
        self.dropped = 0
        self.stop_event = threading.Event()
        self.subs = []
        self.user_subs: dict[str, object] = {}
        self.keys_of_user = keys_of_user
        for kind, expr in model.subscriptions().items():
            self.subs.append(session.declare_subscriber(expr, self._enqueue(kind)))
        self.threads = [
            threading.Thread(target=self._feed, name="odos-web-feed", daemon=True),
            threading.Thread(target=self._poll, name="odos-web-poll", daemon=True),
        ]
        for t in self.threads:
            t.start()

    def _enqueue(self, kind: str):
        inbox = self.inbox

        def on(sample):
            try:  # never block Zenoh's thread: a slow page drops samples, counted
                inbox.put_nowait(
                    (kind, str(sample.key_expr), sample.payload.to_bytes(), time.time())
                )
            except queue.Full:
                self.dropped += 1

        return on

    def _feed(self) -> None:
        while not self.stop_event.is_set():
            try:
                kind, key, raw, t = self.inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            self.model.on_sample(kind, key, raw, t)

    def _sync_user_keys(self) -> None:
        """Subscribe to the keys of added fields that no default subscription covers."""
        wanted = {k for k in self.keys_of_user() if not _covered(k)}
        for key in list(self.user_subs):
            if key not in wanted:
                self.user_subs.pop(key).undeclare()
        for key in wanted - set(self.user_subs):
            try:
                self.user_subs[key] = self.session.declare_subscriber(key, self._enqueue("user"))
            except Exception as exc:  # an invalid key expression: shown on the page's series
                self.model.last_error = f"{key}: {exc}"[:200]

    def _poll(self) -> None:
        last_nodes = last_statics = 0.0
        while not self.stop_event.is_set():
            now = time.monotonic()
            self._sync_user_keys()
            if now - last_statics >= STATICS_EVERY_S:  # latched, like a late ROS subscriber
                last_statics = now
                try:
                    replies = list(self.session.get("*/tf_static", timeout=1.0))
                except Exception:  # the router is away or the session closing: next round
                    replies = []
                for reply in replies:
                    if reply.ok is not None:
                        self.model.on_sample(
                            "tf_static",
                            str(reply.ok.key_expr),
                            reply.ok.payload.to_bytes(),
                            time.time(),
                            published=False,
                        )
            if now - last_nodes >= NODES_EVERY_S:
                last_nodes = now
                try:
                    tokens = alive(self.session, timeout=0.5)
                    infos = collect_nodes(self.session, 1.0)
                except Exception:  # the router is away: the page keeps its last table
                    tokens = infos = None
                if tokens is not None:
                    self.model.set_nodes(tokens, infos, time.time())
            self.stop_event.wait(0.25)

    def set_pose(self, ns: str, x: float, y: float, yaw: float) -> str:
        from ..web import ActionError

        key = Keys(ns).set_pose
        replies = list(self.session.get(f"{key}?x={x!r};y={y!r};yaw={yaw!r}", timeout=3.0))
        if not replies:
            raise ActionError(f"no answer from {key}: is localisation running?")
        if replies[0].err is not None:
            raise ActionError(replies[0].err.payload.to_string())
        p = Codec(Odometry).decode(replies[0].ok.payload.to_bytes()).pose.pose.position
        return f"pose set: x {p.x:.3f} m  y {p.y:.3f} m  yaw {yaw:.3f} rad"

    def close(self) -> None:
        self.stop_event.set()
        for t in self.threads:
            t.join(5)
        for s in self.subs + list(self.user_subs.values()):
            s.undeclare()


def _covered(key: str) -> bool:
    last = key.rsplit("/", 1)[-1]
    return key.count("/") == 1 and last in ("odom", "joint_states", "tf", "tf_static")


def start_web(args, loaded, session) -> tuple[WebServer, WebFeed] | None:
    """The page on --http (None for --http off); prints where, and warns off loopback."""
    if args.http in ("off", "none", ""):
        return None
    from ..web import WebError, parse_http

    host, port = parse_http(args.http)
    settings = loaded.settings
    model = LiveModel(settings.ns, ground_truth=args.ground_truth)
    feed = WebFeed(session, model, model.user_keys)
    web = WebServer(
        model,
        host,
        port,
        set_pose=feed.set_pose if may_set_pose(args) else None,
        page_config={"outline": robot_outline(settings)},
    )
    try:
        web.start()
    except WebError:
        feed.close()
        raise
    if not web.loopback:
        print(
            f"odos view: warning: the page is served on {host}, not loopback: anyone who can "
            f"reach it and has the token in its URL sees the robot"
            + (" and can set its pose" if web.set_pose else ""),
            flush=True,
        )
    print(f"odos view: page on {web.url}", flush=True)
    return web, feed
