"""``odos topic list | echo | hz``: ros2 topic, on Zenoh keys."""

from __future__ import annotations

import argparse
import math
import queue
import statistics
import threading
import time
from collections import defaultdict, deque

import msgspec

from schemas import type_from_encoding

from ..trajectory.series import FieldPathError, field_value
from .common import CliError, add_zenoh, client_session, collect_nodes, latched_keys, load


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "topic",
        help="topic tools: list, echo, hz, pub",
        epilog="example: odos topic echo puzzlebot/odom --once",
    )
    tsub = p.add_subparsers(dest="topic_command", required=True)
    ls = tsub.add_parser(
        "list",
        help="keys seen, their types and rates",
        epilog="example: odos topic list --listen-time 3",
    )
    ls.add_argument("--listen-time", type=float, default=2.0, metavar="S")
    ls.add_argument("--all", action="store_true", help="include odos/ bookkeeping keys")
    add_zenoh(ls)
    ls.set_defaults(func=topic_list)
    e = tsub.add_parser(
        "echo",
        help="print decoded messages, like ros2 topic echo",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos topic echo puzzlebot/odom --once\n"
        "  odos topic echo puzzlebot/joint_states --count 3 --field position",
    )
    e.add_argument("key", help="a key expression, e.g. puzzlebot/odom")
    e.add_argument("--once", action="store_true", help="print one message and exit")
    e.add_argument("--count", type=int, default=0, help="exit after N messages")
    e.add_argument("--field", help="print only this field, e.g. pose.pose.position")
    e.add_argument(
        "--timeout",
        type=float,
        default=0.0,
        metavar="S",
        help="fail if nothing arrives within S seconds (0: wait forever)",
    )
    add_zenoh(e)
    e.set_defaults(func=topic_echo)
    pb = tsub.add_parser(
        "pub",
        help="publish a message, like ros2 topic pub",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  odos topic pub puzzlebot/cmd_vel geometry_msgs/msg/Twist "
        '\'{"linear": {"x": 0.2}, "angular": {"z": 0.5}}\'\n'
        "  odos topic pub puzzlebot/cmd_vel geometry_msgs/msg/Twist '{}' --once",
    )
    pb.add_argument("key")
    pb.add_argument("type", help="ROS type, e.g. geometry_msgs/msg/Twist or geometry_msgs/Twist")
    pb.add_argument(
        "values",
        nargs="?",
        default="{}",
        help="the message in YAML (or JSON) with ROS field names, as ros2 topic pub "
        "takes it: '{linear: {x: 0.1}}' (missing fields: defaults)",
    )
    pb.add_argument(
        "-r", "--rate", type=float, default=10.0, help="messages per second (default 10)"
    )
    pb.add_argument("-1", "--once", action="store_true", help="publish one message and exit")
    pb.add_argument(
        "-t", "--times", "--count", dest="count", type=int, default=0, help="exit after N messages"
    )
    pb.add_argument(
        "-w",
        "--wait-matching",
        type=float,
        default=5.0,
        metavar="S",
        help="wait up to S seconds for a matching subscriber before publishing; none: exit 1 "
        "(default 5)",
    )
    add_zenoh(pb)
    pb.set_defaults(func=topic_pub)
    i = tsub.add_parser(
        "info",
        help="a key's type, publishers, subscribers and queryables",
        epilog="example: odos topic info puzzlebot/cmd_vel",
    )
    i.add_argument("key")
    add_zenoh(i)
    i.set_defaults(func=topic_info)
    h = tsub.add_parser(
        "hz",
        help="message rate and period statistics, like ros2 topic hz",
        epilog="example: odos topic hz puzzlebot/odom --window 100 --count 3",
    )
    h.add_argument("key")
    h.add_argument("--window", type=int, default=10000, help="periods kept (default 10000)")
    h.add_argument("--count", type=int, default=0, help="exit after N reports (0: until Ctrl-C)")
    add_zenoh(h)
    h.set_defaults(func=topic_hz)


def decode(sample) -> tuple[str, object]:
    """(type name, plain data) of a sample: by its encoding when it names an odos type."""
    encoding = str(sample.encoding)
    raw = sample.payload.to_bytes()
    msg_type = type_from_encoding(encoding)
    try:
        data = msgspec.msgpack.decode(raw)
    except msgspec.DecodeError:
        return encoding or "bytes", raw
    return (msg_type.ros_type if msg_type else encoding or "msgpack"), data


def to_text(data, indent: int = 0) -> str:
    """ros2 topic echo's YAML-like layout."""
    pad = "  " * indent
    if isinstance(data, dict):
        lines = []
        for k, v in data.items():
            if isinstance(v, (dict, list)) and v:
                lines.append(f"{pad}{k}:")
                lines.append(to_text(v, indent + 1 if isinstance(v, dict) else indent))
            else:
                lines.append(f"{pad}{k}: {_scalar(v)}")
        return "\n".join(lines)
    if isinstance(data, list):
        out = []
        for v in data:
            if isinstance(v, dict):
                body = to_text(v, indent + 1).lstrip()
                out.append(f"{pad}- {body}")
            else:
                out.append(f"{pad}- {_scalar(v)}")
        return "\n".join(out)
    return pad + _scalar(data)


def _scalar(v) -> str:
    if isinstance(v, str):
        return f"'{v}'"
    if isinstance(v, list):
        return "[]"
    if isinstance(v, bytes):
        return repr(v)
    return str(v)


def _field(data, path: str):
    """``pose.pose.position`` or ``position[0]`` (ros2 topic echo --field): the library's one
    field-path rule, the same ``odos plot`` and the page read ``KEY:FIELD`` with."""
    try:
        return field_value(data, path)
    except FieldPathError as exc:
        raise CliError(f"--field {path}: {exc} in the message") from None


def topic_list(args: argparse.Namespace) -> int:
    session = client_session(load(args))
    seen: dict[str, list] = defaultdict(list)
    types: dict[str, str] = {}
    lock = threading.Lock()

    def on(sample):
        with lock:
            key = str(sample.key_expr)
            seen[key].append(time.monotonic())
            types[key] = str(sample.encoding)

    sub = session.declare_subscriber("**", on)
    try:
        time.sleep(args.listen_time)
        endpoints = collect_nodes(session, 1.0)
    finally:
        sub.undeclare()
        session.close()
    roles: dict[str, set] = defaultdict(set)
    for info in endpoints:
        for role in ("publishes", "subscribes", "serves"):
            for key, type_name in info.endpoints.get(role, {}).items():
                roles[key].add(role)
                types.setdefault(key, type_name)
    keys = sorted(k for k in set(seen) | set(roles) if args.all or not k.startswith(("odos/", "@")))
    if not keys:
        raise CliError("no messages seen; is `odos up` running and -e right?")
    print(f"{'KEY':<32} {'TYPE':<36} {'RATE Hz':>8}  ROLES")
    for k in keys:
        arr = seen.get(k, [])
        rate = (len(arr) - 1) / (arr[-1] - arr[0]) if len(arr) > 1 and arr[-1] > arr[0] else 0.0
        t = type_from_encoding(types.get(k, ""))
        name = t.ros_type if t else types.get(k, "")
        print(f"{k:<32} {name:<36} {rate:8.1f}  {','.join(sorted(roles.get(k, ())))}")
    return 0


def topic_info(args: argparse.Namespace) -> int:
    """ros2 topic info: the key's type, and which services publish, subscribe or serve it."""
    import zenoh

    with client_session(load(args)) as session:
        endpoints = collect_nodes(session, 1.0)
    ke = zenoh.KeyExpr(args.key)
    found = {"publishes": [], "subscribes": [], "serves": []}
    type_name = ""
    for info in endpoints:
        for role in found:
            for key, t in info.endpoints.get(role, {}).items():
                if ke.intersects(zenoh.KeyExpr(key)):
                    found[role].append(info.service)
                    type_name = type_name or t
    if not any(found.values()):
        raise CliError(f"no live service publishes, subscribes to or serves {args.key}")
    print(f"Key: {args.key}\nType: {type_name}")
    for role, label in (
        ("publishes", "Publisher"),
        ("subscribes", "Subscription"),
        ("serves", "Queryable"),
    ):
        print(
            f"{label} count: {len(found[role])}"
            + (f" ({', '.join(sorted(found[role]))})" if found[role] else "")
        )
    return 0


def topic_echo(args: argparse.Namespace) -> int:
    limit = 1 if args.once else args.count
    wildcard = "*" in args.key or "$" in args.key
    session = client_session(load(args))
    q: queue.Queue = queue.Queue()
    sub = session.declare_subscriber(
        args.key, q.put
    )  # printing happens here, not in Zenoh's thread
    for key in latched_keys(session, args.key):  # tf_static is transient local: ask for it
        for reply in session.get(key, timeout=2.0):
            if reply.ok is not None:
                q.put(reply.ok)
    printed = 0
    try:
        while not limit or printed < limit:
            try:
                sample = q.get(timeout=args.timeout or None)
            except queue.Empty:
                raise CliError(f"no message on {args.key} within {args.timeout} s") from None
            type_name, data = decode(sample)
            if args.field:
                data = _field(data, args.field)
            text = to_text(data) if isinstance(data, (dict, list)) else _scalar(data)
            if wildcard:  # which key, when an expression matches several
                text = f"# {sample.key_expr} ({type_name})\n{text}"
            print(text, "---", sep="\n", flush=True)
            printed += 1
    finally:
        sub.undeclare()
        session.close()
    return 0


def build_message(type_name: str, values: str):
    """A message of ``type_name`` (``pkg/msg/Type`` or ROS's short ``pkg/Type``) from YAML or
    JSON text, validated like any received message."""
    from ruamel.yaml import YAML
    from ruamel.yaml.error import YAMLError

    from schemas import MESSAGE_TYPES, Codec
    from schemas.codec import DecodeError

    parts = type_name.split("/")
    if len(parts) == 2:  # geometry_msgs/Twist, as ros2 topic pub accepts it
        type_name = f"{parts[0]}/msg/{parts[1]}"
    cls = MESSAGE_TYPES.get(type_name)
    if cls is None:
        raise CliError(
            f"type {type_name!r} is not an odos message; one of: {', '.join(sorted(MESSAGE_TYPES))}"
        )
    try:
        data = YAML(typ="safe").load(values) if values.strip() else {}
    except YAMLError as exc:
        raise CliError(
            f"values: not YAML ({str(exc).splitlines()[0]}); e.g. '{{linear: {{x: 0.2}}}}'"
        ) from None
    if data is None:
        data = {}
    codec = Codec(cls)
    try:
        return codec, codec.decode(msgspec.msgpack.encode(data))
    except DecodeError as exc:
        raise CliError(f"values: {exc}") from None


def topic_pub(args: argparse.Namespace) -> int:
    if args.rate <= 0:
        raise CliError(f"--rate {args.rate}: must be > 0")
    codec, msg = build_message(args.type, args.values)
    limit = 1 if args.once else args.count
    session = client_session(load(args))
    expected = {
        t
        for info in collect_nodes(session, 1.0)
        for key, t in info.endpoints.get("subscribes", {}).items()
        if key == args.key
    }
    if expected and codec.msg_type.ros_type not in expected:
        session.close()
        raise CliError(
            f"{args.key} carries {', '.join(sorted(expected))}, not "
            f"{codec.msg_type.ros_type}; its subscribers would refuse every message"
        )
    import zenoh

    pub = session.declare_publisher(args.key, encoding=zenoh.Encoding(codec.encoding))
    payload = codec.encode(msg)
    sent = 0
    try:
        # as `ros2 topic pub -w`: publish once a subscriber matches (Zenoh's matching status
        # is true only if the router told this session of one, which a secured router does
        # only for an identity allowed to publish here); else say so, never "published"
        deadline = time.monotonic() + args.wait_matching
        while not pub.matching_status.matching:
            if time.monotonic() >= deadline:
                hint = (
                    f"; secured, only an identity allowed to publish there reaches it (cmd_vel: "
                    f"--as operator, not {args.identity})"
                    if getattr(args, "secure", None)
                    else "; is the subscribing service running, and -e right?"
                )
                raise CliError(
                    f"no subscriber matched {args.key} within {args.wait_matching:g} s: "
                    f"nothing published{hint}"
                )
            time.sleep(0.02)
        while not limit or sent < limit:
            pub.put(payload)
            sent += 1
            if not limit or sent < limit:
                time.sleep(1.0 / args.rate)
    except KeyboardInterrupt:
        pass
    finally:
        pub.undeclare()
        session.close()
    print(f"published {sent} {codec.msg_type.ros_type} on {args.key}")
    return 0


def period_stats(arrivals) -> tuple[float, float, float, float]:
    """(average rate Hz, min, max, std dev of the period in s) of arrival times in s."""
    periods = [b - a for a, b in zip(arrivals, list(arrivals)[1:], strict=False)]
    if not periods:
        return math.nan, math.nan, math.nan, math.nan
    mean = sum(periods) / len(periods)
    std = statistics.pstdev(periods) if len(periods) > 1 else 0.0
    return 1.0 / mean if mean > 0 else math.inf, min(periods), max(periods), std


def topic_hz(args: argparse.Namespace) -> int:
    session = client_session(load(args))
    arrivals: deque = deque(maxlen=args.window + 1)
    lock = threading.Lock()

    total = [0]

    def on(_sample):
        with lock:
            arrivals.append(time.monotonic())
            total[0] += 1

    sub = session.declare_subscriber(args.key, on)
    reports = 0
    reported_total = 0
    try:
        while not args.count or reports < args.count:
            time.sleep(1.0)
            with lock:
                snapshot, n = list(arrivals), total[0]
            if len(snapshot) < 2 or n == reported_total:
                # as ros2 topic hz: a publisher that stopped must not look alive
                print("no new messages", flush=True)
                reports += 1
                continue
            reported_total = n
            rate, lo, hi, std = period_stats(snapshot)
            print(
                f"average rate: {rate:.3f}\n\tmin: {lo:.3f}s max: {hi:.3f}s std dev: {std:.5f}s "
                f"window: {len(snapshot)}",
                flush=True,
            )
            reports += 1
    finally:
        sub.undeclare()
        session.close()
    return 0
