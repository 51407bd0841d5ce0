"""``odos tf echo | tree | check``: the TF tools of ROS (tf2_echo, view_frames) on odos."""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections import defaultdict, deque

import numpy as np
import zenoh

from schemas import Codec, Keys, TFMessage, TransformStamped

from ..plotting import draw_frame_tree
from ..tf import (
    NANOSECONDS_PER_SECOND,
    RigidTransform,
    TfBuffer,
    TransformError,
    check_tree,
    insert_message,
    rpy_from_quaternion,
)
from .common import CliError, add_zenoh, client_session, load


class TfListener:
    """Fills a TfBuffer from ``{ns}/tf`` and ``{ns}/tf_static`` (queried too: statics are sent
    once, so a listener that starts later asks for them)."""

    def __init__(self, session: zenoh.Session, keys: Keys, cache_time: float = 10.0):
        self.buffer = TfBuffer(cache_time)
        self.lock = threading.Lock()
        self.codec = Codec(TFMessage)
        self.arrivals: dict[str, deque] = defaultdict(lambda: deque(maxlen=100))
        self.parents: dict[str, set[str]] = defaultdict(set)
        self._subs = [
            session.declare_subscriber(keys.tf, lambda s: self._on(s, False)),
            session.declare_subscriber(keys.tf_static, lambda s: self._on(s, True)),
        ]
        for reply in session.get(keys.tf_static, timeout=2.0):
            if reply.ok is not None:
                self._on(reply.ok, True)

    def _on(self, sample, static: bool) -> None:
        try:
            msg = self.codec.decode(sample.payload.to_bytes())
        except ValueError:  # not a TFMessage: nothing to insert
            return
        now = time.monotonic()
        with self.lock:
            for ts in msg.transforms:
                try:
                    insert_message(self.buffer, ts, static=static)
                except TransformError:  # an invalid transform: the others still count
                    continue
                self.arrivals[ts.child_frame_id].append(now)
                self.parents[ts.child_frame_id].add(ts.header.frame_id)

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "tf",
        help="TF tools: echo, lookup, tree, check",
        epilog="example: odos tf echo map base_footprint",
    )
    tsub = p.add_subparsers(dest="tf_command", required=True)
    lk = tsub.add_parser(
        "lookup",
        help="one transform from tf_tree's buffer (its queryable), "
        "like lookupTransform(target, source, time)",
        epilog="example: odos tf lookup odom wheel_left_link --time 0",
    )
    lk.add_argument("target").completer = complete_frames
    lk.add_argument("source").completer = complete_frames
    lk.add_argument(
        "--time",
        type=float,
        default=0.0,
        metavar="T",
        help="stamp in s since the epoch (0: the latest common time)",
    )
    add_zenoh(lk)
    lk.set_defaults(func=lookup)
    e = tsub.add_parser(
        "echo",
        help="print a transform repeatedly, like tf2_echo",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos tf echo map base_footprint 5     (5 prints a second, as "
        "tf2_echo)\n  odos tf echo map wheel_left_link --rate 2 --count 5\n"
        "(the pose of TARGET in SOURCE, as tf2_echo SOURCE TARGET)",
    )
    e.add_argument("source").completer = complete_frames
    e.add_argument("target").completer = complete_frames
    e.add_argument(
        "positional_rate", nargs="?", type=float, metavar="RATE", help="as tf2_echo's: --rate"
    )
    e.add_argument("--rate", type=float, default=1.0, help="prints per second (default 1)")
    e.add_argument(
        "--timeout",
        type=float,
        default=0.0,
        metavar="S",
        help="give up if the transform is not there within S seconds (0: wait, as tf2_echo)",
    )
    e.add_argument("--count", type=int, default=0, help="stop after N prints (0: until Ctrl-C)")
    add_zenoh(e)
    e.set_defaults(func=echo)
    t = tsub.add_parser(
        "tree",
        help="frames with parent, rate and age; a picture like view_frames",
        epilog="example: odos tf tree --png frames.png --dot frames.dot",
    )
    t.add_argument("--listen-time", type=float, default=2.0, metavar="S")
    t.add_argument("--png", help="draw the tree into this PNG file")
    t.add_argument("--dot", help="write the tree as Graphviz DOT")
    add_zenoh(t)
    t.set_defaults(func=tree)
    c = tsub.add_parser(
        "check",
        help="check the tree against REP-105 and explain what is wrong",
        epilog="example: odos tf check --ns robot1",
    )
    c.add_argument("--listen-time", type=float, default=2.0, metavar="S")
    add_zenoh(c, ["tf_tree", "localisation"])
    c.set_defaults(func=check)


def complete_frames(prefix: str, parsed_args, **_) -> list[str]:
    """argcomplete: the frames tf_tree publishes now (its statics, half a second of tf)."""
    try:
        _, session, listener = _listener(parsed_args)
    except Exception:  # completion never prints an error into the user's shell line
        return []
    try:
        time.sleep(0.5)
        with listener.lock:
            frames = set(listener.buffer.frames()) | set(listener.buffer.frames().values())
    finally:
        listener.close()
        session.close()
    return sorted(f for f in frames if f and f.startswith(prefix))


def _listener(args):
    loaded = load(args)
    session = client_session(loaded)
    return loaded, session, TfListener(session, Keys(loaded.settings.ns))


def format_transform(tf, at_ns: int) -> str:
    t, q = tf.translation, tf.rotation
    rpy = rpy_from_quaternion(q)
    return (
        f"At time {at_ns / NANOSECONDS_PER_SECOND:.9f}\n"
        f"- Translation: [{t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}]\n"
        f"- Rotation: in Quaternion (xyzw) [{q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}, {q[3]:.3f}]\n"
        f"- Rotation: in RPY (radian) [{rpy[0]:.3f}, {rpy[1]:.3f}, {rpy[2]:.3f}]\n"
        f"- Rotation: in RPY (degree) [{math.degrees(rpy[0]):.3f}, {math.degrees(rpy[1]):.3f},"
        f" {math.degrees(rpy[2]):.3f}]"
    )


def echo(args: argparse.Namespace) -> int:
    rate = args.positional_rate if args.positional_rate is not None else args.rate
    if rate <= 0:
        raise CliError(f"rate {rate}: must be > 0")
    _, session, listener = _listener(args)
    printed = 0
    said = ""
    try:
        deadline = time.monotonic() + args.timeout
        while args.count == 0 or printed < args.count:
            with listener.lock:
                try:
                    tf, at = listener.buffer.lookup_transform(args.source, args.target, 0)
                except TransformError as exc:
                    reason = f"{type(exc).__name__}: {exc}"
                    if args.timeout and time.monotonic() > deadline:
                        raise CliError(reason) from None
                    tf = None
            if tf is None:
                if reason != said:  # tf2_echo waits for frames that do not exist yet, and says so
                    print(
                        f"Waiting for transform {args.source} -> {args.target}: {reason}",
                        file=sys.stderr,
                        flush=True,
                    )
                    said = reason
                time.sleep(0.1)
                continue
            print(format_transform(tf, at), flush=True)
            printed += 1
            if args.count == 0 or printed < args.count:
                time.sleep(1.0 / rate)
    finally:
        listener.close()
        session.close()
    return 0


def _rows(listener: TfListener):
    now = time.monotonic()
    rows = []
    with listener.lock:
        for child, parent in sorted(listener.buffer.frames().items()):
            info = listener.buffer.edge_info(child)
            arr = listener.arrivals[child]
            rate = (len(arr) - 1) / (arr[-1] - arr[0]) if len(arr) > 1 and arr[-1] > arr[0] else 0.0
            age = now - arr[-1] if arr else math.nan
            rows.append((child, parent, info["static"], rate, age))
    return rows


def tree(args: argparse.Namespace) -> int:
    _, session, listener = _listener(args)
    try:
        time.sleep(args.listen_time)
        rows = _rows(listener)
    finally:
        listener.close()
        session.close()
    if not rows:
        raise CliError("no transforms received: is tf_tree running, and is --ns right?")
    print(f"{'FRAME':<28} {'PARENT':<20} {'KIND':<8} {'RATE Hz':>8} {'AGE s':>7}")
    for child, parent, static, rate, age in rows:
        kind = "static" if static else "dynamic"
        print(
            f"{child:<28} {parent:<20} {kind:<8} {'' if static else f'{rate:8.1f}':>8} {age:7.2f}"
        )
    if args.dot:
        with open(args.dot, "w") as fh:
            fh.write(to_dot(rows))
    if args.png:
        draw_frame_tree(rows, args.png)
    return 0


def to_dot(rows) -> str:
    lines = ["digraph frames {", "  node [shape=box];"]
    for child, parent, static, rate, _ in rows:
        label = "static" if static else f"{rate:.1f} Hz"
        lines.append(f'  "{parent}" -> "{child}" [label="{label}"];')
    return "\n".join(lines + ["}"]) + "\n"


def lookup(args: argparse.Namespace) -> int:
    """Ask tf_tree (``{ns}/tf/lookup``); its errors carry tf2's exception names."""
    loaded = load(args)
    key = Keys(loaded.settings.ns).tf_lookup
    selector = f"{key}?target={args.target};source={args.source};time={args.time!r}"
    with client_session(loaded) as session:
        replies = list(session.get(selector, timeout=3.0))
    if not replies:
        raise CliError(f"no answer from {key}: is tf_tree running in ns {loaded.settings.ns!r}?")
    reply = replies[0]
    if reply.err is not None:
        raise CliError(reply.err.payload.to_string())
    msg = Codec(TransformStamped).decode(reply.ok.payload.to_bytes())
    t, q = msg.transform.translation, msg.transform.rotation
    at_ns = msg.header.stamp.to_nanoseconds()
    print(
        format_transform(
            RigidTransform(np.array([t.x, t.y, t.z]), np.array([q.x, q.y, q.z, q.w])), at_ns
        )
    )
    return 0


def check(args: argparse.Namespace) -> int:
    loaded, session, listener = _listener(args)
    s = loaded.settings
    try:
        time.sleep(args.listen_time)
        with listener.lock:
            problems = check_tree(
                listener.buffer,
                s.frames.map_frame_id,
                s.frame(s.frames.odom_frame_id),
                s.frame(s.frames.base_frame_id),
                listener.parents,
            )
    finally:
        listener.close()
        session.close()
    if problems:
        print("REP-105 check: problems found")
        for p in problems:
            print(f"  - {p}")
        return 1
    print(
        f"REP-105 check: ok ({len(listener.buffer.frames())} frames, one root, "
        f"{s.frames.map_frame_id} -> {s.frame(s.frames.odom_frame_id)} -> "
        f"{s.frame(s.frames.base_frame_id)})"
    )
    return 0
