"""What the page shows, kept bounded and independent of any middleware: per robot namespace the
default series (odos.trajectory.series, the same definitions as ``odos plot``), the odom and
ground-truth paths, the pose with its covariance, the TF frames with their rates and ages; the
fields a user added by ``KEY:FIELD``; the nodes. Fed decoded-or-raw samples by one thread,
read by the HTTP threads, under one lock.

Times are receipt times (wall clock, s), as rqt_plot plots them: every key on one axis
whatever clock each publisher stamps with."""

from __future__ import annotations

import math
import re
import threading
from collections import defaultdict, deque
from dataclasses import dataclass, field

import msgspec
import numpy as np

from schemas import Codec, DecodeError, JointState, NodeInfo, Odometry, PoseStamped, TFMessage

from ..tf import yaw_from_quaternion
from ..trajectory.series import (
    DEFAULT_SERIES,
    FieldPathError,
    SeriesSpec,
    Unwrap,
    field_value,
    numeric,
    parse_field_path,
    parse_key_field,
)
from .buffers import PathTrack, SeriesBuffer, decimate, decimate_aligned

#: a frame is stale when no transform came for this long, or for 5 periods when slower than 5 Hz
STALE_AFTER_S = 1.0
#: consecutive odom poses further apart than this are a jump (set_pose, a reset): the path breaks
PATH_JUMP_M = 0.25
MAX_NAMESPACES = 64
MAX_USER_FIELDS = 16
MAX_FRAMES = 256
#: a stream resends the newest buckets until they are this old (a sample may still be on its way
#: from the Zenoh callback to the buffer when a bucket's end passes)
SETTLE_S = 0.5


def _round(a: np.ndarray, digits: int) -> list:
    return np.round(a, digits).tolist()


class RateMeter:
    """Arrival rate over the newest arrivals (bounded)."""

    def __init__(self, size: int = 100):
        self.times: deque = deque(maxlen=size)

    def tick(self, t: float) -> None:
        self.times.append(t)

    def rate(self) -> float:
        if len(self.times) < 2 or self.times[-1] <= self.times[0]:
            return 0.0
        return (len(self.times) - 1) / (self.times[-1] - self.times[0])

    @property
    def last(self) -> float | None:
        return self.times[-1] if self.times else None


@dataclass
class FrameStat:
    parent: str
    static: bool
    meter: RateMeter = field(default_factory=lambda: RateMeter(50))

    def row(self, child: str, now: float) -> dict:
        rate = self.meter.rate()
        age = max(0.0, now - self.meter.last) if self.meter.last is not None else math.inf
        stale = not self.static and age > max(STALE_AFTER_S, 5.0 / rate if rate else 0.0)
        return {
            "frame": child,
            "parent": self.parent,
            "static": self.static,
            "rate": round(rate, 2),
            "age": round(age, 3) if math.isfinite(age) else None,
            "stale": stale,
        }


class Series:
    """One plotted series: where it reads from and its bounded samples."""

    def __init__(self, key: str, path: str, name: str, unit: str, group: str, transform: str = ""):
        self.key, self.path, self.name, self.unit, self.group = key, path, name, unit, group
        self.parts = parse_field_path(path)
        self.transform = transform
        self.unwrap = Unwrap() if transform == "deg_unwrapped" else None
        self.buffer = SeriesBuffer()
        self.error = ""

    def feed(self, t: float, message) -> None:
        try:
            value = numeric(field_value(message, self.parts))
        except FieldPathError as exc:
            self.error = f"{self.key}:{self.path}: {exc}"
            return
        if value is None:
            self.error = f"{self.key}:{self.path}: not a finite number"
            return
        if self.unwrap is not None:
            value = math.degrees(self.unwrap(value))
        self.error = ""
        self.buffer.append(t, value)

    def describe(self) -> dict:
        return {
            "name": self.name,
            "key": self.key,
            "field": self.path,
            "unit": self.unit,
            "group": self.group,
            "label": f"{self.name} [{self.unit}]" if self.unit else self.name,
        }

    def window(self, t0: float, t1: float, width: int) -> dict:
        t, v = self.buffer.window(t0, t1)
        t, v = decimate(t, v, t0, t1, max(1, width // 2))
        last = self.buffer.last()
        return self.describe() | {
            "t": _round(t, 3),
            "v": _round(v, 6),
            "last": None if last is None else [round(last[0], 3), last[1]],
            "error": self.error,
        }

    def stream(self, sent: dict, now: float, window: float, width: int) -> dict:
        """What a page that has ``sent`` (this stream's state, updated in place) still needs:
        ``append``, the buckets completed since (sent once), and ``tail``, the newest ones
        (replaced by the page each update). Buckets are fixed in time (``width // 2`` per
        window), so the page's plot holds the same points a whole decimation would give."""
        bucket_s = window / max(1, width // 2)
        settled = math.floor((now - SETTLE_S) / bucket_s)  # buckets below this are complete
        done = sent.get("done")
        reset = done is None
        start = now - window if reset else max(now - window, (done + 1) * bucket_s)
        t, v = self.buffer.window(start, now)
        t, v, col = decimate_aligned(t, v, bucket_s)
        fixed = col < settled
        sent["done"] = max(settled - 1, done if done is not None else settled - 1)
        last = self.buffer.last()
        return self.describe() | {
            "reset": reset,
            "append": {"t": _round(t[fixed], 3), "v": _round(v[fixed], 6)},
            "tail": {"t": _round(t[~fixed], 3), "v": _round(v[~fixed], 6)},
            "last": None if last is None else [round(last[0], 3), last[1]],
            "error": self.error,
        }


class Robot:
    """One namespace: its default series, paths, pose, frames."""

    def __init__(self, ns: str):
        self.ns = ns
        self.series = [
            Series(s.key(ns), s.field, s.name, s.unit, s.group, s.transform) for s in DEFAULT_SERIES
        ]
        self.by_topic: dict[str, list[Series]] = defaultdict(list)
        for spec, s in zip(DEFAULT_SERIES, self.series, strict=True):
            self.by_topic[spec.topic].append(s)
        self.odom_path = PathTrack()
        self.truth_path = PathTrack()
        self.pose: dict | None = None
        self.truth: dict | None = None
        self.frames: dict[str, FrameStat] = {}
        self.last_xy: tuple[float, float] | None = None

    def on_odometry(self, t: float, msg: Odometry) -> None:
        for s in self.by_topic["odom"]:
            s.feed(t, msg)
        p, q = msg.pose.pose.position, msg.pose.pose.orientation
        c = msg.pose.covariance
        if (
            self.last_xy is not None
            and math.hypot(p.x - self.last_xy[0], p.y - self.last_xy[1]) > PATH_JUMP_M
        ):
            self.odom_path.reset()
        self.last_xy = (p.x, p.y)
        self.odom_path.add(p.x, p.y)
        self.pose = {
            "x": p.x,
            "y": p.y,
            "yaw": yaw_from_quaternion(q.x, q.y, q.z, q.w),
            "cov": [c[0], c[1], c[7]],  # xx, xy, yy of the 6x6, row-major
            "frame_id": msg.header.frame_id,
            "child_frame_id": msg.child_frame_id,
            "v": msg.twist.twist.linear.x,
            "w": msg.twist.twist.angular.z,
            "t": t,
        }

    def on_joint_state(self, t: float, msg: JointState) -> None:
        for s in self.by_topic["joint_states"]:
            s.feed(t, msg)

    def on_ground_truth(self, t: float, msg: PoseStamped) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        self.truth_path.add(p.x, p.y)
        self.truth = {"x": p.x, "y": p.y, "yaw": yaw_from_quaternion(q.x, q.y, q.z, q.w), "t": t}

    def on_tf(self, t: float, msg: TFMessage, static: bool) -> None:
        for tr in msg.transforms:
            child = tr.child_frame_id
            stat = self.frames.get(child)
            if stat is None:
                if len(self.frames) >= MAX_FRAMES:
                    continue
                stat = self.frames[child] = FrameStat(tr.header.frame_id, static)
            stat.parent, stat.static = tr.header.frame_id, static
            stat.meter.tick(t)


def _truth_pattern(template: str) -> tuple[str, re.Pattern]:
    """The key expression to subscribe to and a regex giving the namespace of a matching key."""
    if "{ns}" not in template:
        return template, re.compile(re.escape(template) + r"$")
    before, after = template.split("{ns}", 1)
    return before + "*" + after, re.compile(re.escape(before) + r"([^/]+)" + re.escape(after) + "$")


class LiveModel:
    """Everything the page shows. ``on_sample`` from one feeding thread; the rest from any."""

    def __init__(self, default_ns: str = "puzzlebot", ground_truth: str = "{ns}/ground_truth"):
        self.lock = threading.Lock()
        self.default_ns = default_ns
        self.robots: dict[str, Robot] = {}
        self.user: dict[str, Series] = {}  # by "key:field"
        self.key_rates: dict[str, RateMeter] = {}
        self.nodes: list[dict] = []
        self.alive_ns: set[str] = set()
        self.rejected: dict[str, int] = defaultdict(int)
        self.last_error = ""
        self.truth_key, self._truth_re = _truth_pattern(ground_truth)
        self._codecs = {
            "odom": Codec(Odometry),
            "joint_states": Codec(JointState),
            "ground_truth": Codec(PoseStamped),
            "tf": Codec(TFMessage),
            "tf_static": Codec(TFMessage),
        }

    # --- feeding -------------------------------------------------------------------------------

    def subscriptions(self) -> dict[str, str]:
        """kind -> key expression: every robot's keys (fleet mode: one page, every namespace)."""
        return {
            "odom": "*/odom",
            "joint_states": "*/joint_states",
            "ground_truth": self.truth_key,
            "tf": "*/tf",
            "tf_static": "*/tf_static",
        }

    def ns_of(self, kind: str, key: str) -> str | None:
        if kind == "ground_truth":
            m = self._truth_re.match(key)
            if m is None:
                return None
            return m.group(1) if m.groups() else self.default_ns
        ns, _, _ = key.rpartition("/")
        return ns or None

    def robot(self, ns: str) -> Robot | None:
        r = self.robots.get(ns)
        if r is None and len(self.robots) < MAX_NAMESPACES:
            r = self.robots[ns] = Robot(ns)
        return r

    def on_sample(self, kind: str, key: str, raw: bytes, t: float, published: bool = True):
        """One sample received at wall time ``t`` (``published``: by a publisher, not a reply to
        our query, so it counts in the key's rate). Bad input is counted by reason, never
        raised."""
        with self.lock:
            meter = self.key_rates.get(key)
            if meter is None and published and len(self.key_rates) < 4 * MAX_NAMESPACES:
                meter = self.key_rates[key] = RateMeter()
            if meter is not None and published:
                meter.tick(t)
            users = [s for s in self.user.values() if s.key == key]
            codec = self._codecs.get(kind)
            try:
                msg = codec.decode(raw) if codec else msgspec.msgpack.decode(raw)
            except (DecodeError, msgspec.DecodeError, ValueError) as exc:
                self.rejected[f"{kind}: {type(exc).__name__}"] += 1
                self.last_error = f"{key}: {exc}"[:200]
                for s in users:
                    s.error = f"{key}: not decodable ({exc})"[:200]
                return
            for s in users:
                s.feed(t, msg)
            if codec is None:
                return
            ns = self.ns_of(kind, key)
            robot = self.robot(ns) if ns else None
            if robot is None:
                return
            if kind == "odom":
                robot.on_odometry(t, msg)
            elif kind == "joint_states":
                robot.on_joint_state(t, msg)
            elif kind == "ground_truth":
                robot.on_ground_truth(t, msg)
            else:
                robot.on_tf(t, msg, static=kind == "tf_static")

    def add_field(self, spec: str) -> Series:
        """A user's ``KEY:FIELD``; raises FieldPathError with a line saying what is wrong."""
        key, path = parse_key_field(spec)
        name = f"{key}:{path}"
        with self.lock:
            if name in self.user:
                return self.user[name]
            if len(self.user) >= MAX_USER_FIELDS:
                raise FieldPathError(f"at most {MAX_USER_FIELDS} added fields; remove one first")
            unwrap = "deg_unwrapped" if path.endswith(".yaw") or path == "yaw" else ""
            s = self.user[name] = Series(
                key, path, name, "deg" if unwrap else "", name, transform=unwrap
            )
            return s

    def remove_field(self, spec: str) -> bool:
        key, path = parse_key_field(spec)
        with self.lock:
            return self.user.pop(f"{key}:{path}", None) is not None

    def user_keys(self) -> set[str]:
        with self.lock:
            return {s.key for s in self.user.values()}

    def set_nodes(self, tokens: list[tuple[str, str, str]], infos: list[NodeInfo], now: float):
        """The live services (liveliness tokens: ns, service, instance id) with what their info
        queryables said; the pid is the one the instance reports (1 in a container)."""
        by_id = {(n.ns, n.service, n.instance): n for n in infos}
        rows = []
        for ns, service, instance in sorted(set(tokens)):
            n = by_id.get((ns, service, instance))
            row = {
                "ns": ns,
                "service": service,
                "instance": instance,
                "pid": n.pid if n is not None else "?",
            }
            if n is None:
                rows.append(row | {"health": "no answer"})
                continue
            publishes = sorted(n.endpoints.get("publishes", {}))
            row |= {
                "health": "busy" if n.busy_s > 5.0 else "ok",
                "busy_s": round(n.busy_s, 2),
                "host": n.host,
                "version": n.version,
                "uptime_s": round(now - n.started, 1),
                "counters": {k: v for k, v in sorted(n.counters.items()) if "reject" not in k},
                "rejected": {k: v for k, v in sorted(n.counters.items()) if "reject" in k},
                "publishes": publishes,
                "parameters": n.parameters,
            }
            rows.append(row)
        with self.lock:
            self.nodes = rows
            self.alive_ns = {ns for ns, _, _ in tokens}

    # --- reading -------------------------------------------------------------------------------

    def namespaces(self) -> list[str]:
        with self.lock:
            return sorted(set(self.robots) | self.alive_ns)

    def series_window(self, ns: str, t0: float, t1: float, width: int) -> list[dict]:
        with self.lock:
            robot = self.robots.get(ns)
            out = [s.window(t0, t1, width) for s in (robot.series if robot else [])]
            return out + [s.window(t0, t1, width) for s in self.user.values()]

    def frame(self, ns: str, cursor: dict, now: float, window: float, width: int) -> dict:
        """One update for a page: ``cursor`` ({"odom": [generation, seq], "truth": [...],
        "series": {name: stream state}}) says which path points and series buckets it holds;
        it is advanced in place."""
        with self.lock:
            robot = self.robots.get(ns)
            out: dict = {"now": round(now, 3), "ns": ns}
            if robot is not None:
                paths = {}
                for name, track in (("odom", robot.odom_path), ("truth", robot.truth_path)):
                    gen, seq = cursor.get(name, (-1, 0))
                    whole, start, points = track.since(gen, seq)
                    paths[name] = {
                        "whole": whole,
                        "start": start,
                        "points": [[round(x, 4), round(y, 4)] for x, y in points],  # 0.1 mm
                    }
                    cursor[name] = (track.generation, track.next_seq)
                out["paths"] = paths
                out["pose"] = robot.pose
                out["truth"] = robot.truth
            shown = (robot.series if robot else []) + list(self.user.values())
            sent = cursor.setdefault("series", {})
            out["series"] = [
                s.stream(sent.setdefault(s.name, {}), now, window, width) for s in shown
            ]
            for name in set(sent) - {s.name for s in shown}:
                del sent[name]
            return out

    def tf_rows(self, ns: str, now: float) -> list[dict]:
        with self.lock:
            robot = self.robots.get(ns)
            if robot is None:
                return []
            return [robot.frames[c].row(c, now) for c in sorted(robot.frames)]

    def nodes_rows(self, now: float) -> list[dict]:
        with self.lock:
            rows = []
            for row in self.nodes:
                rates = {}
                for key in row.get("publishes", ()):
                    meter = self.key_rates.get(key)
                    if meter is not None and meter.last is not None and now - meter.last < 2.0:
                        rates[key] = round(meter.rate(), 1)
                rows.append(row | {"rates": rates})
            return rows

    def status(self) -> dict:
        with self.lock:
            return {"rejected": dict(self.rejected), "last_error": self.last_error}


__all__ = ["LiveModel", "Robot", "Series", "SeriesSpec", "STALE_AFTER_S"]
