"""The baseline service: subscribe to a key and republish the same bytes on another, with the
same runtime (a Node: session, liveliness, signals) and no decode or work. What a Python Zenoh
service costs before odos does anything.

    python -m bench.null_relay -e tcp/127.0.0.1:7447 --from bench/in --to bench/out
"""

from __future__ import annotations

import sys

from odos.runtime import Node, load_or_exit, service_parser
from odos.runtime.node import PUBLISHER_OPTIONS, profiled_callback


def main(argv=None) -> int:
    parser = service_parser(
        "null_relay",
        [],
        "Republish bytes unchanged (benchmark baseline).",
        "python -m bench.null_relay --from a --to b",
    )
    parser.add_argument("--from", dest="src", required=True)
    parser.add_argument("--to", dest="dst", required=True)
    args = parser.parse_known_args(argv)[0]
    loaded = load_or_exit(parser, [a for a in (argv or sys.argv[1:])])
    node = Node("null_relay", loaded.settings)
    pub = node.session.declare_publisher(args.dst, **PUBLISHER_OPTIONS)  # as every odos service
    node._entities.append(pub)
    relay = profiled_callback(lambda s: pub.put(s.payload))  # profiled under ODOS_PROFILE
    node._entities.append(node.session.declare_subscriber(args.src, relay))
    return node.run()


if __name__ == "__main__":
    raise SystemExit(main())
