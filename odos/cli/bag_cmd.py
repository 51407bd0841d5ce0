"""``odos record OUT [KEYS...]`` and ``odos play IN``: ros2 bag record / play on Zenoh."""

from __future__ import annotations

import argparse
import queue
import time
from pathlib import Path

import msgspec

from schemas import MESSAGE_TYPES, Codec, Keys, type_from_encoding

from ..bag import BagError, BagWriter, bag_info, read_bag, reindex_bag
from ..ros2 import qos_of_topic
from ..ros2.graph import parse_rmw_key, ros_name
from ..runtime.signals import stop_on_signals
from .common import (
    CliError,
    add_zenoh,
    client_session,
    latched_keys,
    load,
    positive_number,
    progress,
)
from .topics import Graph, OneFormatPerName, ros_domain, subscription_keys, user_key


def add_parsers(sub) -> None:
    b = sub.add_parser(
        "bag",
        help="bag tools: info and reindex (like ros2 bag info and reindex)",
        epilog="example: odos bag info run1",
    )
    bsub = b.add_subparsers(dest="bag_command", required=True)
    for name, func, help_text, example in (
        ("info", info, "duration, topics, counts, types and QoS of a bag", "odos bag info run1"),
        (
            "reindex",
            reindex,
            "make a bag whose recorder was killed readable again, like ros2 bag reindex",
            "odos bag reindex run1   (the damaged file is kept as run1.mcap.damaged)",
        ),
    ):
        tool = bsub.add_parser(name, help=help_text, epilog=f"example: {example}")
        tool.add_argument("bag", help="bag folder (or its .mcap file)")
        tool.set_defaults(func=func)

    r = sub.add_parser(
        "record",
        help="record keys into a rosbag2 MCAP bag (ROS 2 types, CDR)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos record run1 --duration 30\n"
        "  odos record run2 puzzlebot/odom puzzlebot/tf\n"
        "then: ros2 bag info run1, or open run1/run1.mcap in Foxglove",
    )
    r.add_argument("out", help="bag folder to create")
    r.add_argument("keys", nargs="*", help="keys (default: every topic of --ns)")
    r.add_argument(
        "--duration",
        type=float,
        default=0.0,
        metavar="S",
        help="stop after S seconds (0: until Ctrl-C)",
    )
    add_zenoh(r)
    r.set_defaults(func=record)
    p = sub.add_parser(
        "play",
        help="publish a recorded bag back onto Zenoh at its pace, like ros2 bag play",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos play run1 --rate 2 --loop\n"
        "  odos play run1 --topics /puzzlebot/odom /puzzlebot/tf --start-offset 5\n"
        "  odos play run1 --remap puzzlebot:=replay   (beside a live puzzlebot, not mixed)",
    )
    p.add_argument(
        "bag", help="bag folder written by odos record (or any rosbag2 with these types)"
    )
    p.add_argument("--rate", type=positive_number, default=1.0, help="speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument(
        "--topics", nargs="+", metavar="TOPIC", default=[], help="play only these (wildcards too)"
    )
    p.add_argument(
        "--remap",
        nargs="+",
        metavar="FROM:=TO",
        default=[],
        help="rename topics: a whole name, or a leading part of it (puzzlebot:=replay puts "
        "/puzzlebot/odom on /replay/odom)",
    )
    p.add_argument(
        "--start-offset",
        type=float,
        default=0.0,
        metavar="S",
        help="start this many seconds into the bag",
    )
    add_zenoh(p)
    p.set_defaults(func=play)


def reindex(args: argparse.Namespace) -> int:
    done = reindex_bag(args.bag)
    if done["complete"]:
        how = "the file was complete: only its metadata.yaml was lost"
    else:
        how = "the file ends inside a record" if done["cut"] else "the file ends between records"
        how += "; what the recorder still held in memory, its last chunk, was never written"
    print(f"reindexed {done['path']}: {done['messages']} messages ({how})")
    for topic, n in sorted(done["topics"].items()):
        print(f"  {topic}: {n}")
    for topic, why in sorted(done["skipped"].items()):
        print(f"  {topic}: skipped ({why})")
    return 0


def info(args: argparse.Namespace) -> int:
    i = bag_info(args.bag)
    print(
        f"Files:             {i['path']}\nStorage id:        {i['storage']}\n"
        f"Duration:          {i['duration_ns'] / 1e9:.3f}s\n"
        f"Start:             {i['start_ns'] / 1e9:.3f}\nEnd:               {i['end_ns'] / 1e9:.3f}"
        f"\nMessages:          {i['messages']}"
    )
    for n, t in enumerate(i["topics"]):
        qos = "; ".join(
            f"{q['reliability']} {q['durability']} depth {q['depth']}" for q in t["qos"]
        )
        print(
            f"{'Topic information: ' if n == 0 else ' ' * 19}Topic: {t['topic']} | Type: "
            f"{t['type']} | Count: {t['count']} | Serialization Format: {t['serialization']} | "
            f"QoS: {qos or 'none'}"
        )
    return 0


def record(args: argparse.Namespace) -> int:
    """Session and subscribers first, the bag only once they are up; whatever this command
    created is removed on any failure (and when nothing came), so a retry starts clean."""
    loaded = load(args)
    out = Path(args.out)
    if out.exists():
        raise CliError(f"{out}: already exists (rosbag2 writes a new folder); give another name")
    if not out.parent.is_dir():
        raise CliError(f"{out}: the folder {out.parent} does not exist")
    keys = [user_key(k) for k in args.keys] or list(Keys(loaded.settings.ns).all_topics().values())
    domain = ros_domain(loaded)
    session = client_session(loaded)
    samples: queue.Queue = queue.Queue()
    stop = stop_on_signals()  # SIGTERM, SIGINT; the handler itself takes no lock
    writer = None
    try:
        # callbacks only enqueue; decoding and disk writes happen in this thread
        subs = [
            session.declare_subscriber(k, lambda s: samples.put((time.time_ns(), s)))
            for key in keys
            for k in subscription_keys(key, domain)
        ]
        graph = Graph(session, 1.0)  # the types of bridge keys, which carry none
        latched = {key for k in keys for key in latched_keys(session, k)}
        for k in sorted(latched):  # transient local: ask for what was sent before we started
            for reply in session.get(k, timeout=2.0):
                if reply.ok is not None:
                    samples.put((time.time_ns(), reply.ok))
        writer = BagWriter(out)
        skipped, start = _record_loop(writer, samples, graph, stop, args.duration, subs, session)
    except BaseException:
        if writer is not None:
            writer.abandon()
        raise
    finally:
        session.close()
    total = sum(writer.counts.values())
    if not total:
        writer.abandon()
        raise CliError(
            f"nothing arrived on {', '.join(keys)} in {time.monotonic() - start:.1f} s: no bag "
            f"written (is `odos up` running, --ns right? `odos topic list` shows the keys)"
        )
    print(
        f"recorded {total} messages into {args.out} in {time.monotonic() - start:.1f} s"
        + (f" ({skipped} skipped: no ROS 2 type known)" if skipped else "")
    )
    for key, n in sorted(writer.counts.items()):
        print(f"  /{key}: {n}")
    return 0


def _record_loop(writer, samples, graph, stop, duration, subs, session):
    one_format = OneFormatPerName()
    skipped = 0
    start = time.monotonic()
    bar = progress(desc="record", unit="msg")
    try:
        while not stop.is_set() and not (duration and time.monotonic() - start >= duration):
            try:
                t_ns, sample = samples.get(timeout=0.1)
            except queue.Empty:
                writer.flush_if_due()  # a quiet spell: what came before it goes to the disk
                continue
            skipped += not _write(writer, t_ns, sample, graph, one_format)
            bar.update(1)
    finally:
        for s in subs:
            s.undeclare()
        while not samples.empty():
            t_ns, sample = samples.get()
            skipped += not _write(writer, t_ns, sample, graph, one_format)
        writer.close()
        bar.close()
    return skipped, start


def _write(writer: BagWriter, t_ns: int, sample, graph, one_format) -> bool:
    """A native sample re-encoded in CDR; a ROS 2 one (rmw_zenoh, bridge) written verbatim."""
    key = str(sample.key_expr)
    msg_type = type_from_encoding(str(sample.encoding))
    try:
        if msg_type is not None:
            if not one_format.accept("/" + key, "odos"):
                return True
            data = msgspec.msgpack.decode(sample.payload.to_bytes())
            writer.write(key, msg_type.ros_type, t_ns, data)
            return True
        parsed = parse_rmw_key(key)
        ros_type = parsed.ros_type if parsed else graph.type_of(key)
        if not ros_type:
            return False
        name = ros_name(key)
        if not one_format.accept(name, "ros2"):
            return True
        topic = graph.topics.get(key)
        qos = graph.qos_of(topic) if topic else qos_of_topic(name)
        writer.write_cdr(name, ros_type, t_ns, sample.payload.to_bytes(), qos)
    except (msgspec.DecodeError, BagError, KeyError, TypeError, ValueError):
        return False
    return True


def parse_remaps(rules: list[str]) -> list[tuple[str, str]]:
    """``FROM:=TO`` rules (ROS's remap syntax) as key pairs, each side a valid key."""
    out = []
    for rule in rules:
        src, sep, dst = rule.partition(":=")
        if not sep or not src.strip("/") or not dst.strip("/"):
            raise CliError(f"--remap {rule!r}: write FROM:=TO, e.g. /puzzlebot:=/replay")
        out.append((user_key(src, "--remap FROM"), user_key(dst, "--remap TO")))
    return out


def remap(key: str, rules: list[tuple[str, str]]) -> str:
    """The first rule whose FROM is the whole key or a leading part of it (up to a '/')."""
    for src, dst in rules:
        if key == src:
            return dst
        if key.startswith(src + "/"):
            return dst + key[len(src) :]
    return key


def select(messages: list, topics: list[str], start_offset: float) -> list:
    """The messages of ``topics`` (key expressions) from ``start_offset`` s into the bag."""
    import zenoh

    wanted = [zenoh.KeyExpr(t) for t in topics]
    t_start = messages[0][2] + round(start_offset * 1e9)
    return [
        m
        for m in messages
        if m[2] >= t_start
        and (not wanted or any(w.intersects(zenoh.KeyExpr(m[0])) for w in wanted))
    ]


def play(args: argparse.Namespace) -> int:
    if args.rate <= 0:
        raise CliError(f"--rate {args.rate}: must be > 0")
    if args.start_offset < 0:
        raise CliError(f"--start-offset {args.start_offset}: seconds >= 0")
    topics = [user_key(t, "--topics") for t in args.topics]
    rules = parse_remaps(args.remap)
    messages = list(read_bag(args.bag))
    if not messages:
        raise CliError(f"{args.bag}: no messages")
    duration = (messages[-1][2] - messages[0][2]) / 1e9
    messages = select(messages, topics, args.start_offset)
    if not messages:
        raise CliError(
            f"{args.bag}: no messages"
            + (f" on {', '.join(topics)}" if topics else "")
            + (f" after {args.start_offset} s" if args.start_offset else "")
            + f" (it lasts {duration:.1f} s; odos bag info lists its topics)"
        )
    unplayable = sorted({(t, k) for k, t, _, _ in messages if t not in MESSAGE_TYPES})
    if unplayable:  # said, never skipped without a word
        listed = ", ".join(f"{k} ({t})" for t, k in unplayable[:5])
        if len(unplayable) == len({(t, k) for k, t, _, _ in messages}):
            raise CliError(
                f"{args.bag}: no topic of a type odos plays: {listed}; it plays "
                f"{', '.join(sorted(MESSAGE_TYPES))}"
            )
        print(f"{args.bag}: not played, of a type odos does not play: {listed}")
    messages = [(remap(k, rules), t, ns, d) for k, t, ns, d in messages]
    session = client_session(load(args))
    stop = stop_on_signals()  # SIGTERM, SIGINT; the handler itself takes no lock
    codecs: dict[str, Codec] = {}
    pubs = {}
    latched: dict[str, tuple[bytes, str]] = {}  # transient-local keys: the last payload
    sent = 0

    def answer_latched(query) -> None:
        payload, encoding = latched[str(query.key_expr)]
        query.reply(query.key_expr, payload, encoding=encoding)

    try:
        while not stop.is_set():
            t0 = messages[0][2]
            wall0 = time.monotonic()
            for key, typename, t_ns, data in progress(messages, desc="play", unit="msg"):
                delay = wall0 + (t_ns - t0) / 1e9 / args.rate - time.monotonic()
                if delay > 0 and stop.wait(delay):
                    break
                cls = MESSAGE_TYPES.get(typename)
                if cls is None:
                    continue
                codec = codecs.setdefault(typename, Codec(cls))
                if key not in pubs:
                    import zenoh

                    pubs[key] = session.declare_publisher(
                        key, encoding=zenoh.Encoding(codec.encoding)
                    )
                    if qos_of_topic(key).transient_local:  # tf_static stays latched, as ROS
                        pubs[key + "?"] = session.declare_queryable(key, answer_latched)
                payload = codec.encode(msgspec.convert(data, cls))
                if qos_of_topic(key).transient_local:
                    latched[key] = (payload, codec.encoding)
                pubs[key].put(payload)
                sent += 1
            if not args.loop:
                break
    finally:
        for p in pubs.values():
            p.undeclare()
        session.close()
    print(f"played {sent} messages from {args.bag}")
    return 0
