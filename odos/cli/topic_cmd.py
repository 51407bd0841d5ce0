"""``odos topic list | echo | hz | info | pub``: ros2 topic, on Zenoh keys and ROS names."""

from __future__ import annotations

import argparse
import math
import queue
import statistics
import sys
import threading
import time
from collections import defaultdict, deque

import msgspec
import zenoh

from ..ros2.graph import describe_qos, parse_rmw_key, ros_name
from ..trajectory.series import FieldPathError, field_value
from .common import CliError, add_zenoh, client_session, collect_nodes, latched_keys, load
from .topics import (
    Graph,
    OneFormatPerName,
    decode_sample,
    ros_domain,
    subscription_keys,
    user_key,
)


def add_parsers(sub) -> None:
    p = sub.add_parser(
        "topic",
        help="topic tools: list, echo, hz, info, pub",
        epilog="example: odos topic echo /puzzlebot/odom --once",
    )
    tsub = p.add_subparsers(dest="topic_command", required=True)
    ls = tsub.add_parser(
        "list",
        help="topics seen (ROS names), their types, rates, formats and roles",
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
        epilog="examples:\n  odos topic echo /puzzlebot/odom --once --no-arr\n"
        "  odos topic echo puzzlebot/joint_states --count 3 --field position\n"
        "  odos topic echo /puzzlebot/odom --csv --field pose.pose.position",
    )
    key_argument(e, "a ROS name or key expression, e.g. /puzzlebot/odom or 'puzzlebot/*'")
    e.add_argument("--once", action="store_true", help="print one message and exit")
    e.add_argument("--count", type=int, default=0, help="exit after N messages")
    e.add_argument("--field", help="print only this field, e.g. pose.pose.position")
    e.add_argument("--no-arr", action="store_true", help="do not print arrays (their size only)")
    e.add_argument("--csv", action="store_true", help="one comma-separated line per message")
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
        epilog="examples:\n  odos topic pub /puzzlebot/cmd_vel geometry_msgs/msg/Twist "
        "'{linear: {x: 0.2}, angular: {z: 0.5}}' -r 10\n"
        "  odos topic pub -1 -w 1 puzzlebot/cmd_vel geometry_msgs/Twist '{}'",
    )
    key_argument(pb, "a ROS name or key, e.g. /puzzlebot/cmd_vel")
    pb.add_argument("type", help="ROS type, e.g. geometry_msgs/msg/Twist or geometry_msgs/Twist")
    pb.add_argument(
        "values",
        nargs="?",
        default="{}",
        help="the message in YAML (or JSON) with ROS field names, as ros2 topic pub "
        "takes it: '{linear: {x: 0.1}}' (missing fields: defaults)",
    )
    pb.add_argument(
        "-r", "--rate", type=float, default=1.0, help="messages per second (default 1, as ros2)"
    )
    pb.add_argument("-1", "--once", action="store_true", help="publish one message and exit")
    pb.add_argument(
        "-t", "--times", "--count", dest="count", type=int, default=0, help="exit after N messages"
    )
    pb.add_argument(
        "-w",
        "--wait-matching-subscriptions",
        dest="wait_matching",
        type=int,
        default=1,
        metavar="N",
        help="publish once N subscribers of the key match (default 1; 0: at once)",
    )
    pb.add_argument(
        "--wait-timeout",
        type=float,
        default=5.0,
        metavar="S",
        help="give up after S seconds without them: nothing published, exit 2 (default 5; "
        "0: wait forever)",
    )
    add_zenoh(pb)
    pb.set_defaults(func=topic_pub)
    i = tsub.add_parser(
        "info",
        help="a topic's type, publishers, subscribers and queryables (-v: their QoS)",
        epilog="example: odos topic info /puzzlebot/cmd_vel -v",
    )
    key_argument(i, "a ROS name or key, e.g. /puzzlebot/cmd_vel")
    i.add_argument("-v", "--verbose", action="store_true", help="every endpoint and its QoS")
    add_zenoh(i)
    i.set_defaults(func=topic_info)
    h = tsub.add_parser(
        "hz",
        help="message rate and period statistics, like ros2 topic hz",
        epilog="example: odos topic hz /puzzlebot/odom /puzzlebot/tf --window 100 --count 3",
    )
    h.add_argument("keys", nargs="+", metavar="KEY", help="one block per topic (wildcards too)")
    h.add_argument("--window", type=int, default=10000, help="periods kept (default 10000)")
    h.add_argument("--count", type=int, default=0, help="exit after N reports (0: until Ctrl-C)")
    add_zenoh(h)
    h.set_defaults(func=topic_hz)


def key_argument(parser, help_text: str, name: str = "key", nargs=None):
    """A positional key, completed from the live graph (shell completion)."""
    action = parser.add_argument(name, help=help_text, nargs=nargs)
    action.completer = complete_keys
    return action


def complete_keys(prefix: str, parsed_args, **_) -> list[str]:
    """argcomplete: the ROS names of what the router has now (a short timeout)."""
    try:
        loaded = load(parsed_args)
        session = client_session(loaded)
    except Exception:  # completion never prints an error into the user's shell line
        return []
    try:
        graph = Graph(session, timeout=0.5)
        names = {t.name for t in graph.topics.values() if not t.key.startswith("odos/")}
    finally:
        session.close()
    return sorted(n for n in names if n.startswith(prefix) or n.lstrip("/").startswith(prefix))


def to_text(data, indent: int = 0, no_arr: bool = False) -> str:
    """ros2 topic echo's YAML-like layout (``no_arr``: an array's size in its place)."""
    pad = "  " * indent
    if isinstance(data, dict):
        lines = []
        for k, v in data.items():
            if isinstance(v, list) and no_arr:
                lines.append(f"{pad}{k}: '<sequence of {len(v)} values>'")
            elif isinstance(v, (dict, list)) and v:
                lines.append(f"{pad}{k}:")
                lines.append(to_text(v, indent + 1 if isinstance(v, dict) else indent, no_arr))
            else:
                lines.append(f"{pad}{k}: {_scalar(v)}")
        return "\n".join(lines)
    if isinstance(data, list):
        if no_arr:
            return f"{pad}'<sequence of {len(data)} values>'"
        out = []
        for v in data:
            if isinstance(v, dict):
                body = to_text(v, indent + 1, no_arr).lstrip()
                out.append(f"{pad}- {body}")
            else:
                out.append(f"{pad}- {_scalar(v)}")
        return "\n".join(out)
    return pad + _scalar(data)


def to_csv(data, no_arr: bool = False) -> str:
    """ros2 topic echo --csv: every leaf value in field order, comma separated."""
    out: list[str] = []

    def walk(v) -> None:
        if isinstance(v, dict):
            for x in v.values():
                walk(x)
        elif isinstance(v, list):
            if not no_arr:
                for x in v:
                    walk(x)
        else:
            out.append(v if isinstance(v, str) else repr(v) if isinstance(v, bytes) else str(v))

    walk(data)
    return ",".join(out)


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
    samples: dict[str, object] = {}
    lock = threading.Lock()

    def on(sample):
        with lock:
            key = str(sample.key_expr)
            seen[key].append(time.monotonic())
            samples.setdefault(key, sample)

    sub = session.declare_subscriber("**", on)
    try:
        time.sleep(args.listen_time)
        graph = Graph(session, 1.0)
    finally:
        sub.undeclare()
        session.close()
    with lock:
        firsts = dict(samples)
    rows = []
    for key in sorted(set(seen) | set(graph.topics)):
        if not args.all and key.startswith(("odos/", "@")):
            continue
        topic = graph.topics.get(key)
        ros_type, fmt = (topic.ros_type, topic.fmt) if topic else ("", "odos")
        if key in firsts:  # the sample says how it travels (MessagePack or CDR)
            d = decode_sample(firsts[key], graph)
            ros_type, fmt = ros_type or d.ros_type, d.fmt
        arr = seen.get(key, [])
        rate = (len(arr) - 1) / (arr[-1] - arr[0]) if len(arr) > 1 and arr[-1] > arr[0] else 0.0
        roles = ",".join(sorted(topic.roles)) if topic else ""
        rows.append((ros_name(key), ros_type or "?", f"{rate:.1f}", fmt, roles or "-"))
    if not rows:
        raise CliError("no messages seen; is `odos up` running and -e right?")
    rows.sort(key=lambda r: (r[0], r[3]))
    print_table(("TOPIC", "TYPE", "RATE Hz", "FORMAT", "ROLES"), rows, right=(2,))
    return 0


def print_table(header, rows, right=()) -> None:
    """Columns as wide as their longest cell, so long ROS names never break the table."""
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]

    def line(cells):
        return "  ".join(
            (f"{c:>{w}}" if i in right else f"{c:<{w}}")
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ).rstrip()

    print(line(header))
    for r in rows:
        print(line(r))


def topic_info(args: argparse.Namespace) -> int:
    """ros2 topic info: the topic's type, and who publishes, subscribes to or serves it."""
    key = user_key(args.key)
    with client_session(load(args)) as session:
        graph = Graph(session, 1.0)
    topics = graph.matching(key)
    if not topics:
        raise CliError(f"no live service or ROS 2 node publishes, subscribes to or serves {key}")
    first = True
    for topic in topics:
        if not first:
            print()
        first = False
        print(f"Topic: {topic.name}\nKey: {topic.key}\nFormat: {topic.fmt}")
        if topic.request:
            print(f"Type: {topic.request} (request)\nReply type: {topic.ros_type}")
        else:
            print(f"Type: {topic.ros_type}")
        for role, label in (
            ("publishes", "Publisher"),
            ("subscribes", "Subscription"),
            ("serves", "Queryable"),
        ):
            who = sorted(topic.roles.get(role, ()))
            print(f"{label} count: {len(who)}" + (f" ({', '.join(who)})" if who else ""))
        if args.verbose:
            qos = graph.qos_of(topic)
            for role, label in (("publishes", "PUBLISHER"), ("subscribes", "SUBSCRIPTION")):
                for node in sorted(topic.roles.get(role, ())):
                    print(
                        f"\nNode name: {node}\nEndpoint type: {label}\nQoS profile:\n"
                        f"  {describe_qos(qos)}"
                    )
    return 0


def topic_echo(args: argparse.Namespace) -> int:
    key = user_key(args.key)
    limit = 1 if args.once else args.count
    wildcard = "*" in key
    loaded = load(args)
    session = client_session(loaded)
    q: queue.Queue = queue.Queue()
    # printing happens here, not in Zenoh's thread
    subs = [
        session.declare_subscriber(k, q.put) for k in subscription_keys(key, ros_domain(loaded))
    ]
    for latched in latched_keys(session, key):  # tf_static is transient local: ask for it
        for reply in session.get(latched, timeout=2.0):
            if reply.ok is not None:
                q.put(reply.ok)
    graph = Graph(session, 1.0)
    if q.empty() and not any(t.roles.get("publishes") for t in graph.matching(key)):
        print(f"WARNING: topic [/{key}] does not appear to be published yet", file=sys.stderr)
    one_format = OneFormatPerName()
    printed = 0
    try:
        while not limit or printed < limit:
            try:
                sample = q.get(timeout=args.timeout or None)
            except queue.Empty:
                raise CliError(f"no message on {args.key} within {args.timeout} s") from None
            d = decode_sample(sample, graph)
            if not one_format.accept(d.name, d.fmt):
                continue
            data = _field(d.data, args.field) if args.field else d.data
            if args.csv:
                text = to_csv(data, args.no_arr)
            elif isinstance(data, (dict, list)):
                text = to_text(data, no_arr=args.no_arr)
            else:
                text = _scalar(data)
            if wildcard and not args.csv:  # which topic, when an expression matches several
                text = f"# {d.name} ({d.ros_type})\n{text}"
            print(text, *(() if args.csv else ("---",)), sep="\n", flush=True)
            printed += 1
    finally:
        for s in subs:
            s.undeclare()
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
    key = user_key(args.key)
    codec, msg = build_message(args.type, args.values)
    limit = 1 if args.once else args.count
    wanted = args.wait_matching
    if wanted < 0 or args.wait_timeout < 0:
        raise CliError(f"-w {wanted} --wait-timeout {args.wait_timeout:g}: both must be >= 0")
    session = client_session(load(args))
    try:
        expected = {
            t
            for info in collect_nodes(session, 1.0)
            for k, t in info.endpoints.get("subscribes", {}).items()
            if k == key
        }
        if expected and codec.msg_type.ros_type not in expected:
            raise CliError(
                f"{key} carries {', '.join(sorted(expected))}, not "
                f"{codec.msg_type.ros_type}; its subscribers would refuse every message"
            )

        pub = session.declare_publisher(key, encoding=zenoh.Encoding(codec.encoding))
        try:
            _wait_subscribers(session, pub, key, wanted, args)
            sent = _publish_loop(pub, codec.encode(msg), limit, args.rate)
        finally:
            pub.undeclare()
    finally:
        session.close()
    print(f"published {sent} {codec.msg_type.ros_type} on {key}")
    return 0


def _subscriber_count(session, pub, key: str) -> int:
    """Subscribers of ``key`` the graph knows (odos's services by their endpoints, ROS 2 nodes
    by their tokens); a plain Zenoh subscriber, which the graph does not list, counts as one
    once the router routes to it."""
    known = sum(len(t.roles.get("subscribes", ())) for t in Graph(session, 0.5).matching(key))
    matching = pub.matching_status.matching
    return max(known, 1) if matching else 0


def _wait_subscribers(session, pub, key: str, wanted: int, args) -> None:
    """ros2 topic pub -w N: publish only once N subscribers of the key match. Zenoh's matching
    status is true only if the router told this session of one, which a secured router does
    only for an identity allowed to publish here: else say so, never "published"."""
    if wanted <= 0:
        return
    said = False
    deadline = time.monotonic() + args.wait_timeout
    while _subscriber_count(session, pub, key) < wanted:
        if args.wait_timeout and time.monotonic() >= deadline:
            hint = (
                f"; secured, only an identity allowed to publish there reaches it (cmd_vel: "
                f"--as operator, not {args.identity})"
                if getattr(args, "secure", None)
                else "; is the subscribing service running, and -e right?"
            )
            raise CliError(
                f"no subscriber matched {key} within {args.wait_timeout:g} s: "
                f"nothing published{hint}"
            )
        if not said:
            print(f"Waiting for at least {wanted} matching subscription(s)...", flush=True)
            said = True
        time.sleep(0.05)


def _publish_loop(pub, payload: bytes, limit: int, rate: float) -> int:
    sent = 0
    try:
        while not limit or sent < limit:
            pub.put(payload)
            sent += 1
            if not limit or sent < limit:
                time.sleep(1.0 / rate)
    except KeyboardInterrupt:
        pass
    return sent


def period_stats(arrivals) -> tuple[float, float, float, float]:
    """(average rate Hz, min, max, std dev of the period in s) of arrival times in s."""
    periods = [b - a for a, b in zip(arrivals, list(arrivals)[1:], strict=False)]
    if not periods:
        return math.nan, math.nan, math.nan, math.nan
    mean = sum(periods) / len(periods)
    std = statistics.pstdev(periods) if len(periods) > 1 else 0.0
    return 1.0 / mean if mean > 0 else math.inf, min(periods), max(periods), std


def topic_hz(args: argparse.Namespace) -> int:
    """One block per topic: every key given, and every topic a wildcard covers."""
    keys = [user_key(k) for k in args.keys]
    loaded = load(args)
    session = client_session(loaded)
    domain = ros_domain(loaded)
    arrivals: dict[str, deque] = {}
    totals: dict[str, int] = defaultdict(int)
    lock = threading.Lock()
    one_format = OneFormatPerName()

    expressions = [k for key in keys for k in subscription_keys(key, domain)]
    ke = [zenoh.KeyExpr(k) for k in expressions]

    def on(index: int):
        def count(sample):
            key = str(sample.key_expr)
            # a sample that several of the given keys cover is counted by the first only
            if next(i for i, k in enumerate(ke) if k.intersects(sample.key_expr)) != index:
                return
            parsed = parse_rmw_key(key)
            name, fmt = (parsed.name, "rmw_zenoh") if parsed else ("/" + key, "other")
            with lock:
                if not one_format.accept(name, fmt):
                    return
                arrivals.setdefault(name, deque(maxlen=args.window + 1)).append(time.monotonic())
                totals[name] += 1

        return count

    subs = [session.declare_subscriber(k, on(i)) for i, k in enumerate(expressions)]
    several = len(keys) > 1 or any("*" in k for k in keys)
    reported: dict[str, int] = {}
    reports = 0
    try:
        while not args.count or reports < args.count:
            time.sleep(1.0)
            with lock:
                snapshot = {n: (list(a), totals[n]) for n, a in arrivals.items()}
            names = sorted(snapshot) or (["/" + k for k in keys] if several else [])
            if not names:
                print("no new messages", flush=True)
            for name in names:
                times, n = snapshot.get(name, ([], 0))
                head = f"{name}\n" if several else ""
                if len(times) < 2 or n == reported.get(name):
                    # as ros2 topic hz: a publisher that stopped must not look alive
                    print(f"{head}no new messages", flush=True)
                    continue
                reported[name] = n
                rate, lo, hi, std = period_stats(times)
                print(
                    f"{head}average rate: {rate:.3f}\n\tmin: {lo:.3f}s max: {hi:.3f}s std dev: "
                    f"{std:.5f}s window: {len(times)}",
                    flush=True,
                )
            reports += 1
    finally:
        for s in subs:
            s.undeclare()
        session.close()
    return 0
