"""``odos record OUT [KEYS...]`` and ``odos play IN``: ros2 bag record / play on Zenoh."""

from __future__ import annotations

import argparse
import queue
import signal
import threading
import time

import msgspec

from schemas import MESSAGE_TYPES, Codec, Keys, type_from_encoding

from ..bag import BagError, BagWriter, bag_info, read_bag
from ..ros2 import qos_of_topic
from .common import CliError, add_zenoh, client_session, latched_keys, load, progress


def add_parsers(sub) -> None:
    b = sub.add_parser(
        "bag", help="bag tools: info (like ros2 bag info)", epilog="example: odos bag info run1"
    )
    bsub = b.add_subparsers(dest="bag_command", required=True)
    bi = bsub.add_parser(
        "info",
        help="duration, topics, counts, types and QoS of a bag",
        epilog="example: odos bag info run1",
    )
    bi.add_argument("bag", help="bag folder (or its .mcap file)")
    bi.set_defaults(func=info)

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
        help="publish a recorded bag back onto Zenoh at its pace",
        epilog="example: odos play run1 --rate 2 --loop",
    )
    p.add_argument(
        "bag", help="bag folder written by odos record (or any rosbag2 with these types)"
    )
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (default 1)")
    p.add_argument("--loop", action="store_true", help="start again at the end")
    add_zenoh(p)
    p.set_defaults(func=play)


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
    loaded = load(args)
    keys = args.keys or list(Keys(loaded.settings.ns).all_topics().values())
    writer = BagWriter(args.out)
    session = client_session(loaded)
    samples: queue.Queue = queue.Queue()
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    # callbacks only enqueue; serialisation and disk writes happen in this thread
    subs = [session.declare_subscriber(k, lambda s: samples.put((time.time_ns(), s))) for k in keys]
    latched = {key for k in keys for key in latched_keys(session, k)}
    for k in sorted(latched):  # transient local: ask for what was sent before we started
        for reply in session.get(k, timeout=2.0):
            if reply.ok is not None:
                samples.put((time.time_ns(), reply.ok))
    skipped = 0
    start = time.monotonic()
    bar = progress(desc="record", unit="msg")
    try:
        while not stop.is_set() and not (
            args.duration and time.monotonic() - start >= args.duration
        ):
            try:
                t_ns, sample = samples.get(timeout=0.1)
            except queue.Empty:
                continue
            skipped += not _write(writer, t_ns, sample)
            bar.update(1)
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        while not samples.empty():
            t_ns, sample = samples.get()
            skipped += not _write(writer, t_ns, sample)
        writer.close()
        bar.close()
    total = sum(writer.counts.values())
    print(
        f"recorded {total} messages into {args.out} in {time.monotonic() - start:.1f} s"
        + (f" ({skipped} skipped: not odos messages)" if skipped else "")
    )
    for key, n in sorted(writer.counts.items()):
        print(f"  /{key}: {n}")
    return 0


def _write(writer: BagWriter, t_ns: int, sample) -> bool:
    msg_type = type_from_encoding(str(sample.encoding))
    if msg_type is None:
        return False
    try:
        data = msgspec.msgpack.decode(sample.payload.to_bytes())
        writer.write(str(sample.key_expr), msg_type.ros_type, t_ns, data)
    except (msgspec.DecodeError, BagError, KeyError, TypeError, ValueError):
        return False
    return True


def play(args: argparse.Namespace) -> int:
    if args.rate <= 0:
        raise CliError(f"--rate {args.rate}: must be > 0")
    messages = list(read_bag(args.bag))
    if not messages:
        raise CliError(f"{args.bag}: no messages")
    session = client_session(load(args))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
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
