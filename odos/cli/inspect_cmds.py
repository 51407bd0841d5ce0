"""``odos probe``, ``odos nodes`` and ``odos config show``."""

from __future__ import annotations

import argparse
import time

import zenoh

from schemas import INFO_ALL, Codec, NodeInfo

from ..config import describe, to_toml
from ..runtime import alive
from .common import CliError, add_zenoh, client_session, load


def add_parsers(sub) -> None:
    p = sub.add_parser("probe", help="exit 0 if a service's liveliness token is seen (healthcheck)",
                       epilog="example: odos probe localisation -e tcp/router:7447")
    p.add_argument("service", help="router, encoder_bridge, localisation, tf_tree or joint_states")
    p.add_argument("--timeout", type=float, default=2.0, metavar="S")
    add_zenoh(p)
    p.set_defaults(func=probe)

    p = sub.add_parser("nodes", help="the live services: ns, name, host, pid, version, counters",
                       epilog="example: odos nodes -e tcp/127.0.0.1:7447")
    p.add_argument("--timeout", type=float, default=2.0, metavar="S")
    add_zenoh(p)
    p.set_defaults(func=nodes)

    p = sub.add_parser("config", help="configuration tools",
                       epilog="example: odos config show --params-file deploy/odos.toml")
    csub = p.add_subparsers(dest="config_command", required=True)
    show = csub.add_parser("show", help="the effective configuration and where each value came from",
                           epilog="example: ODOS_NS=robot1 odos config show -p localisation.kr=0.01")
    show.add_argument("--toml", action="store_true",
                      help="print a complete TOML file (every key, its effective value)")
    add_zenoh(show)
    show.set_defaults(func=config_show)


def probe(args: argparse.Namespace) -> int:
    loaded = load(args)
    session = client_session(loaded)
    try:
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            if alive(session, loaded.settings.ns, args.service, timeout=0.5):
                print(f"{args.service}: alive")
                return 0
            time.sleep(0.1)
    finally:
        session.close()
    print(f"{args.service}: no liveliness token in ns {loaded.settings.ns!r}")
    return 1


def collect_nodes(session, timeout: float) -> list[NodeInfo]:
    codec = Codec(NodeInfo)
    out = []
    # every service answers, not only the best match (Zenoh's default query target)
    for reply in session.get(INFO_ALL, target=zenoh.QueryTarget.ALL,
                             consolidation=zenoh.ConsolidationMode.NONE, timeout=timeout):
        if reply.ok is not None:
            try:
                out.append(codec.decode(reply.ok.payload.to_bytes()))
            except ValueError:
                continue
    return sorted(out, key=lambda n: (n.ns, n.service, n.pid))


def nodes(args: argparse.Namespace) -> int:
    """The live services from their liveliness tokens; host, version and counters from their
    info queryables (a service whose info does not answer in time is still listed)."""
    session = client_session(load(args))
    try:
        tokens = alive(session, timeout=args.timeout)
        infos = {(n.ns, n.service, n.pid): n for n in collect_nodes(session, args.timeout)}
    finally:
        session.close()
    if not tokens:
        raise CliError("no odos service is alive; is `odos up` running and -e right?")
    print(f"{'NANOSECONDS_PER_SECOND':<12} {'SERVICE':<15} {'HOST':<16} {'PID':>7} {'VERSION':<8} {'UPTIME':>8}"
          f"  COUNTERS")
    now = time.time()
    for ns, service, pid in sorted(tokens):
        n = infos.get((ns, service, pid))
        if n is None:
            print(f"{ns:<12} {service:<15} {'?':<16} {pid:>7} {'?':<8} {'?':>8}  (no info reply)")
            continue
        counters = ", ".join(f"{k}={v}" for k, v in sorted(n.counters.items()))
        print(f"{ns:<12} {service:<15} {n.host[:16]:<16} {pid:>7} {n.version:<8} "
              f"{now - n.started:7.0f}s  {counters}")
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
