"""``python -m services.<name>``: the one entry-point shape of every service."""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Callable, Sequence

from ..config import (
    ConfigError,
    LoadedConfig,
    OneLineArgumentParser,
    Settings,
    add_config_arguments,
    config_from_args,
)
from .node import Node, served_namespaces
from .processes import tls_refusal_hint
from .session import zenoh_reason
from .signals import stop_on_signals

#: What a service declares on its node; it may return a loop to run in the main thread.
Setup = Callable[[Node], Callable[[threading.Event], None] | None]


def service_parser(
    name: str, sections: Sequence[str], description: str, example: str, prog: str = ""
) -> argparse.ArgumentParser:
    """``prog``: the program's name in its usage and errors (default python -m services.NAME)."""
    parser = OneLineArgumentParser(
        prog=prog or f"python -m services.{name}",
        description=description,
        epilog=f"example:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_config_arguments(parser, sections, identity=name)
    return parser


def load_or_exit(parser: argparse.ArgumentParser, argv: Sequence[str] | None) -> LoadedConfig:
    """Parse flags and load the configuration; invalid configuration exits 2 naming the key,
    before any Zenoh session is opened."""
    args = parser.parse_args(argv)
    try:
        return config_from_args(args)
    except ConfigError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")


#: s between two attempts of a client service to reach its router at start
ROUTER_RETRY_S = 1.0


def service_main(
    name: str,
    sections: Sequence[str],
    description: str,
    example: str,
    setup: Setup,
    argv: Sequence[str] | None = None,
    check: Callable[[Settings], None] | None = None,
) -> int:
    """``check(settings)``: the service's own checks of its configuration, run before any
    session opens (a ValueError names the key; the program stops with exit 2)."""
    parser = service_parser(name, sections, description, example)
    loaded = load_or_exit(parser, argv)
    if check is not None:
        try:
            check(loaded.settings)
        except ValueError as exc:
            parser.exit(2, f"{parser.prog}: error: {exc}\n")
    node, waiting = None, None
    while node is None:
        try:
            node = Node(name, loaded.settings, sections=sections)
        except ConfigError as exc:
            parser.exit(2, f"{parser.prog}: error: {exc}\n")
        except Exception as exc:  # the session could not open: say so in one line
            reason = zenoh_reason(exc)
            z = loaded.settings.zenoh
            if z.mode != "client" or "Unable to connect" not in reason:
                print(
                    f"{parser.prog}: error: cannot open the Zenoh session: {reason}",
                    file=sys.stderr,
                )
                return 1
            # a client whose router is not up (yet, or again: a Wi-Fi drop, a router
            # restarting) waits for it, as a ROS 2 node waits for its rmw_zenoh router;
            # exiting made a supervisor count deaths until it gave the whole stack up
            if waiting is None:
                waiting = stop_on_signals()
                where = ", ".join(z.connect) or f"the endpoints of {z.config}"
                print(
                    f"{parser.prog}: waiting for the router at {where} "
                    f"({tls_refusal_hint(z.connect) or reason}); trying again every "
                    f"{ROUTER_RETRY_S:g} s",
                    file=sys.stderr,
                    flush=True,
                )
            if waiting.wait(ROUTER_RETRY_S):
                return 0  # stopped (SIGTERM, SIGINT) while waiting
    if waiting is not None and waiting.is_set():  # the stop came during the last attempt
        node.close()
        return 0
    # the robots it will serve (a fleet's localisation.namespaces, not --ns), before it
    # subscribes to or publishes anything
    if not node.unique(served_namespaces(loaded.settings, name)):
        node.close()
        return 2
    try:
        loop = setup(node)
    except (ConfigError, ValueError, OSError) as exc:
        node.close()
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    return node.run(loop)
