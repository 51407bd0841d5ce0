"""``python -m services.<name>``: the one entry-point shape of every service."""

from __future__ import annotations

import argparse
import sys
import threading
from collections.abc import Callable, Sequence
from typing import TypeVar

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

Opened = TypeVar("Opened")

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


def open_waiting_for_router(
    prog: str, settings: Settings, opener: Callable[[], Opened]
) -> tuple[Opened | None, int | None]:
    """``opener()`` (a Node, a session), again every ROUTER_RETRY_S while a client's router is
    not up (yet, or again: a Wi-Fi drop, a router restarting), as a ROS 2 node waits for its
    rmw_zenoh router: exiting made a supervisor count deaths until it gave the stack up. The
    wait is said in one line and ends on SIGTERM or SIGINT. Returns (what opened, None), or
    an exit code: (None, 1) when the session cannot open for another reason (said in one
    line), (None, 0) when stopped while waiting, (what opened, 0) when the stop came during
    the attempt that opened it (the caller closes it). A ConfigError is the caller's."""
    waiting = None
    while True:
        try:
            opened = opener()
        except ConfigError:
            raise
        except Exception as exc:  # the session could not open: say so in one line
            reason = zenoh_reason(exc)
            z = settings.zenoh
            if z.mode != "client" or "Unable to connect" not in reason:
                print(f"{prog}: error: cannot open the Zenoh session: {reason}", file=sys.stderr)
                return None, 1
            if waiting is None:
                waiting = stop_on_signals()
                where = ", ".join(z.connect) or f"the endpoints of {z.config}"
                print(
                    f"{prog}: waiting for the router at {where} "
                    f"({tls_refusal_hint(z.connect) or reason}); trying again every "
                    f"{ROUTER_RETRY_S:g} s",
                    file=sys.stderr,
                    flush=True,
                )
            if waiting.wait(ROUTER_RETRY_S):
                return None, 0  # stopped (SIGTERM, SIGINT) while waiting
            continue
        if waiting is not None and waiting.is_set():
            return opened, 0
        return opened, None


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
    try:
        node, code = open_waiting_for_router(
            parser.prog,
            loaded.settings,
            lambda: Node(name, loaded.settings, sections=sections),
        )
    except ConfigError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    if code is not None:  # it did not open, or the stop came while it waited
        if node is not None:
            node.close()
        return code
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
