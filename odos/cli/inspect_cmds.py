"""``odos probe``, ``odos nodes`` and ``odos config show``."""

from __future__ import annotations

import argparse
import json
import math
import time
from collections import Counter
from pathlib import Path

from schemas import Codec, Keys, NodeInfo, Odometry, info_key

from ..config import LIVE_PARAMETERS, describe, not_live_reason, parameters_to_toml, to_toml
from ..runtime import alive
from .common import CliError, add_zenoh, client_session, collect_nodes, load


def add_parsers(sub) -> None:
    sp = sub.add_parser(
        "set-pose",
        help="move the estimate (localisation's set_pose, like "
        "diff_drive_controller's ~/set_odometry)",
        epilog="example: odos set-pose 1.0 2.0 0.5 --secure deploy/secure --as operator",
    )
    sp.add_argument("x", type=float, help="m")
    sp.add_argument("y", type=float, help="m")
    sp.add_argument("yaw", type=float, help="rad")
    add_zenoh(sp)
    sp.set_defaults(func=set_pose)

    pa = sub.add_parser(
        "param",
        help="a running service's effective parameters (ros2 param)",
        epilog="examples:\n  odos param list localisation\n"
        "  odos param get localisation kinematics.wheel_radius",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    psub = pa.add_subparsers(dest="param_command", required=True)
    pl = psub.add_parser(
        "list",
        help="every key and value of a running service",
        epilog="example: odos param list localisation",
    )
    pl.add_argument("service")
    add_zenoh(pl)
    pl.set_defaults(func=param_list)
    pg = psub.add_parser(
        "get",
        help="one key of a running service",
        epilog="example: odos param get localisation kinematics.wheel_radius",
    )
    pg.add_argument("service")
    pg.add_argument("key", help="a dotted key, e.g. kinematics.wheel_radius")
    add_zenoh(pg)
    pg.set_defaults(func=param_get)

    ps = psub.add_parser(
        "set",
        help="change a parameter of a running service, if it can change live "
        f"({', '.join(k for keys in LIVE_PARAMETERS.values() for k in keys)}); the others "
        "are refused with the reason",
        epilog="example: odos param set encoder_bridge encoder_bridge.linear_speed 0.3 "
        "--secure deploy/secure --as operator",
    )
    ps.add_argument("service")
    ps.add_argument("key", help="a dotted key, e.g. encoder_bridge.linear_speed")
    ps.add_argument("value")
    add_zenoh(ps)
    ps.set_defaults(func=param_set)
    pd = psub.add_parser(
        "dump",
        help="a running service's parameters as TOML that --params-file reads (ros2 param dump)",
        epilog="example: odos param dump localisation --out localisation.toml",
    )
    pd.add_argument("service")
    pd.add_argument("--out", metavar="TOML", help="write here (default: print)")
    add_zenoh(pd)
    pd.set_defaults(func=param_dump)

    c = sub.add_parser(
        "certs",
        help="make a CA, a router certificate and one identity per service"
        " and tool (mutual TLS), with their Zenoh configs and an ACL",
        epilog="examples: odos certs deploy/secure --host router --host robot.local\n"
        "  odos certs deploy/secure --robots robot1,robot2 --ca ~/odos-ca",
    )
    c.add_argument("dir", help="folder to write into")
    c.add_argument(
        "--host",
        action="append",
        metavar="NAME_OR_IP",
        help="another name or address of the router (repeatable)",
    )
    c.add_argument("--force", action="store_true", help="replace existing identities")
    c.add_argument(
        "--ca",
        metavar="CA_DIR",
        help="issue the identities from the CA kept in CA_DIR (ca.pem, ca.key); only ca.pem is "
        "copied, so the CA's key never needs to sit next to the services",
    )
    c.add_argument(
        "--robots",
        metavar="NS,NS",
        help="grants per robot namespace: one folder of identities per robot (DIR/robot1/...), "
        "none of which may drive, set_pose or feed another robot; monitor stays fleet-wide",
    )
    c.add_argument(
        "--params-file",
        metavar="FILE",
        help="odos TOML whose [ros2] section names the ROS 2 topics the ACL grants "
        "(default: the defaults, both formats)",
    )
    c.set_defaults(func=certs)

    p = sub.add_parser(
        "probe",
        help="exit 0 if a service's token is seen and that instance answers, not stuck "
        "(a check through the router)",
        epilog="example: odos probe localisation -e tcp/router:7447",
    )
    p.add_argument("service", help="router, encoder_bridge, localisation, tf_tree or joint_states")
    p.add_argument("--timeout", type=float, default=2.0, metavar="S")
    p.add_argument(
        "--max-busy",
        type=float,
        default=5.0,
        metavar="S",
        help="unhealthy if a handler has been running this long (a frozen service)",
    )
    add_zenoh(p)
    p.set_defaults(func=probe)

    p = sub.add_parser(
        "nodes",
        help="the live services: ns, name, instance, host, pid, version, counters",
        epilog="example: odos nodes -e tcp/127.0.0.1:7447",
    )
    p.add_argument("--timeout", type=float, default=2.0, metavar="S")
    add_zenoh(p)
    p.set_defaults(func=nodes)

    p = sub.add_parser(
        "config",
        help="configuration tools",
        epilog="example: odos config show --params-file deploy/odos.toml",
    )
    csub = p.add_subparsers(dest="config_command", required=True)
    show = csub.add_parser(
        "show",
        help="the effective configuration and where each value came from",
        epilog="example: ODOS_NS=robot1 odos config show -p localisation.kr=0.01",
    )
    show.add_argument(
        "--toml",
        action="store_true",
        help="print a complete TOML file (every key, its effective value)",
    )
    add_zenoh(show)
    show.set_defaults(func=config_show)


def set_pose(args: argparse.Namespace) -> int:
    for name in ("x", "y", "yaw"):  # said here in its words (the reply named a float's range)
        if not math.isfinite(getattr(args, name)):
            raise CliError(f"{name} {getattr(args, name)!r}: not a number a pose can hold")
    loaded = load(args)
    key = Keys(loaded.settings.ns).set_pose
    with client_session(loaded) as session:
        replies = list(
            session.get(f"{key}?x={args.x!r};y={args.y!r};yaw={args.yaw!r}", timeout=3.0)
        )
    if not replies:
        raise CliError(
            f"no answer from {key}: is localisation running (and, secured, are you --as operator)?"
        )
    if replies[0].err is not None:
        raise CliError(replies[0].err.payload.to_string())
    odom = Codec(Odometry).decode(replies[0].ok.payload.to_bytes())
    p = odom.pose.pose.position
    print(f"pose set: x {p.x:.3f} m  y {p.y:.3f} m  yaw {args.yaw:.3f} rad")
    return 0


def _parameters(args) -> dict:
    loaded = load(args)
    with client_session(loaded) as session:
        for info in collect_nodes(session, 2.0):
            if info.service == args.service and info.ns == loaded.settings.ns:
                return info.parameters
    raise CliError(
        f"{args.service} in ns {loaded.settings.ns!r} does not answer; `odos nodes` lists what runs"
    )


def _flatten(tree: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in tree.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def param_list(args: argparse.Namespace) -> int:
    for key, value in sorted(_flatten(_parameters(args)).items()):
        print(f"{key} = {value!r}")
    return 0


def param_get(args: argparse.Namespace) -> int:
    flat = _flatten(_parameters(args))
    if args.key not in flat:
        raise CliError(f"{args.key}: no such key (odos param list {args.service})")
    print(repr(flat[args.key]))
    return 0


def param_set(args: argparse.Namespace) -> int:
    """Only a live parameter is sent; the service validates it as a file's value is."""
    reason = not_live_reason(args.service, args.key)
    if reason:
        raise CliError(reason)
    loaded = load(args)
    key = Keys(loaded.settings.ns).set_parameters
    with client_session(loaded) as session:
        replies = list(session.get(f"{key}?key={args.key};value={args.value}", timeout=3.0))
    if not replies:
        raise CliError(
            f"no answer from {key}: is {args.service} running its simulator (and, secured, are "
            f"you --as operator)?"
        )
    if replies[0].err is not None:
        raise CliError(replies[0].err.payload.to_string())
    value = json.loads(replies[0].ok.payload.to_string())[args.key]
    print(f"Set parameter successful: {args.key} = {value!r}")
    return 0


def param_dump(args: argparse.Namespace) -> int:
    text = parameters_to_toml(
        _parameters(args), f"parameters of {args.service} (odos param dump; --params-file reads it)"
    )
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)
        print(f"wrote {args.out}")
    else:
        print(text, end="")
    return 0


def certs(args: argparse.Namespace) -> int:
    from ..config import load_config
    from ..security import make_certs, shared_ros_names

    robots = [r.strip() for r in (args.robots or "").split(",") if r.strip()]
    settings = load_config(args.params_file, env={}).settings if args.params_file else None
    written = make_certs(
        args.dir,
        args.host or [],
        force=args.force,
        ca_dir=args.ca,
        robots=robots,
        settings=settings,
    )
    out = Path(args.dir)
    secret = sorted(str(p.relative_to(out)) for p in written if p.suffix == ".key")
    print(
        f"wrote {len(written)} files in {args.dir} (folder 0700): the router's certificate (SAN "
        f"127.0.0.1, localhost{''.join(', ' + h for h in args.host or [])}), one certificate, "
        f"key and Zenoh client config <identity>.json5 per identity"
        + (f" (per robot in {', '.join(r + '/' for r in robots)})" if robots else "")
        + ", router.json5 with the ACL"
    )
    print(f"SECRET (mode 0600, give each only to the host that runs it): {' '.join(secret)}")
    if args.ca:
        print(f"the CA's key stayed in {args.ca}; only its certificate ca.pem was copied")
    else:
        print(
            f"ca.key is the CA's private key: it belongs on no robot and in no image; move it "
            f"off this folder (e.g. to an offline USB stick) and issue new identities with "
            f"`odos certs {args.dir} --ca <that folder> --force`"
        )
    if robots:
        shared = shared_ros_names(robots, settings)
        if shared:
            print(
                f"note: the ROS 2 topics {', '.join(shared)} are outside the robots' namespaces, "
                f"so every robot's identities share them; give each robot its own names in the "
                f"[ros2] section (--params-file)"
            )
    print(f"run: odos up --secure {args.dir}    tools: odos nodes --secure {args.dir} --as monitor")
    return 0


def probe(args: argparse.Namespace) -> int:
    """Healthy = a liveliness token of the service AND an answer from that very instance (its
    info queryable, with its instance id: a Zenoh session id, never a pid, which is 1 in every
    container), within the timeout, with no handler stuck for more than --max-busy seconds. A
    foreign token alone does not pass; a token odos did not make (another shape) is ignored; on
    a secured router the ACL lets only the service's own identity declare either."""
    loaded = load(args)
    codec = Codec(NodeInfo)
    ns = loaded.settings.ns
    problem = f"no liveliness token in ns {ns!r}"
    ignored: Counter = Counter()
    with client_session(loaded) as session:
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            for _, service, instance in alive(
                session, ns, args.service, timeout=0.5, ignored=ignored
            ):
                replies = [
                    r.ok
                    for r in session.get(info_key(ns, service, instance), timeout=1.0)
                    if r.ok is not None
                ]
                try:
                    info = codec.decode(replies[0].payload.to_bytes()) if replies else None
                except ValueError:
                    info = None
                if info is None or (info.service, info.instance) != (service, instance):
                    problem = f"a token for instance {instance}, but no answer from it"
                elif info.busy_s > args.max_busy:
                    problem = f"instance {instance} is stuck in a handler for {info.busy_s:.1f} s"
                else:
                    print(f"{args.service}: alive (instance {instance}, pid {info.pid})")
                    return 0
            time.sleep(0.1)
    if ignored:
        problem += f" ({sum(ignored.values())} tokens odos did not make ignored)"
    print(f"{args.service}: {problem}")
    return 1


def nodes(args: argparse.Namespace) -> int:
    """The live services from their liveliness tokens, one row per instance (its Zenoh session
    id, unique across restarts and hosts; the pid is shown, but in a container every pid is
    1); host, version and counters from that instance's info queryable. A token whose
    instance does not answer in time is still listed, marked; tokens odos did not make (another
    shape) are ignored and counted."""
    session = client_session(load(args))
    ignored: Counter = Counter()
    try:
        tokens = alive(session, timeout=args.timeout, ignored=ignored)
        infos = {(n.ns, n.service, n.instance): n for n in collect_nodes(session, args.timeout)}
    finally:
        session.close()
    if not tokens:
        raise CliError("no odos service is alive; is `odos up` running and -e right?")
    print(
        f"{'NAMESPACE':<12} {'SERVICE':<15} {'INSTANCE':<12} {'HOST':<16} {'PID':>7} "
        f"{'VERSION':<8} {'UPTIME':>8}  COUNTERS"
    )
    now = time.time()
    for ns, service, instance in sorted(tokens):
        n = infos.get((ns, service, instance))
        if n is None:
            print(
                f"{ns:<12} {service:<15} {instance[:12]:<12} {'?':<16} {'?':>7} {'?':<8} "
                f"{'?':>8}  (no info reply from this instance)"
            )
            continue
        counters = ", ".join(f"{k}={v}" for k, v in sorted(n.counters.items()))
        print(
            f"{ns:<12} {service:<15} {instance[:12]:<12} {n.host[:16]:<16} {n.pid:>7} "
            f"{n.version:<8} {n.uptime_s or now - n.started:7.0f}s  {counters}"
        )
    if ignored:
        print(f"({sum(ignored.values())} liveliness tokens odos did not make ignored)")
    return 0


def config_show(args: argparse.Namespace) -> int:
    loaded = load(args)
    if args.toml:
        print(to_toml(loaded.settings), end="")
        return 0
    width = max(len(k) for k, _, _ in describe(loaded))
    for key, value, source in describe(loaded):
        print(f"{key:<{width}} = {value!r:<28} # {source}")
    return 0
