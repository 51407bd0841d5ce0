"""``odos router``: a Zenoh router (a Python session in router mode; no zenohd is on PyPI).

Listens on router.listen (tcp/127.0.0.1:7447 by default); ``--config`` takes the same JSON5 file
as zenohd, e.g. deploy/router.json5. It is a Node like the services, so it has a liveliness token
and answers ``odos probe router``.
"""

from __future__ import annotations

import json
import sys

import msgspec

from ..config import ConfigError
from .node import Node
from .processes import exposure_warning, standby_until_told
from .service import load_or_exit, service_parser
from .session import check_endpoints, open_session, same_endpoint, zenoh_config, zenoh_reason


def _config_listen(s) -> list[str]:
    """The listen endpoints of the router's JSON5 file (a list, or one per mode)."""
    found = json.loads(zenoh_config(s.zenoh, mode="router").get_json("listen/endpoints"))
    if isinstance(found, dict):
        found = found.get("router", [])
    return list(found or [])


def main(argv=None, prog: str = "") -> int:
    """``prog``: the name its usage and errors give (`odos router`)."""
    parser = service_parser(
        "router",
        ["router"],
        "Run a Zenoh router for odos. -e/--connect (or router.connect) names the routers it "
        "joins, as zenohd's -e: a robot's router joining the external unit's.",
        "odos router -l tcp/127.0.0.1:7447",
        prog=prog,
    )
    loaded = load_or_exit(parser, argv)
    s = loaded.settings
    if loaded.source_of("zenoh.connect").startswith("flag"):
        # -e on a router's own command line means what it means to zenohd: the routers it
        # joins (router.connect). A configuration file's or the environment's zenoh.connect
        # stays the services' (odos up hands its children one file): never joined.
        joined = [*s.router.connect, *(e for e in s.zenoh.connect if e not in s.router.connect)]
        s = msgspec.structs.replace(s, router=msgspec.structs.replace(s.router, connect=joined))
    # -l on the command line wins; then router.listen if it was set or no JSON5 file is given
    # (a file's own listen endpoints are kept when neither says otherwise)
    if s.zenoh.listen:
        listen = s.zenoh.listen
    elif s.zenoh.config and loaded.source_of("router.listen") == "default":
        listen = []
    else:
        listen = s.router.listen
    if not standby_until_told():  # a warm spare of odos up's whose group went away
        return 0
    try:
        # named by where they came from: open_session below would call them zenoh.connect
        check_endpoints("router.connect", s.router.connect)
        check_endpoints(
            "zenoh.listen (-l)" if s.zenoh.listen else "router.listen", listen, listening=True
        )
        if itself := [e for e in s.router.connect if any(same_endpoint(e, x) for x in listen)]:
            raise ConfigError(
                f"router.connect: {itself[0]!r} is this router's own listen endpoint; it joins "
                f"other routers (the unit's: tcp/ecu.local:7447)"
            )
        # router.connect, never zenoh.connect: a child's configuration connects to this router
        session = open_session(s.zenoh, mode="router", listen=listen, connect=s.router.connect)
    except ConfigError as exc:
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    except Exception as exc:
        reason = zenoh_reason(exc)
        if "os error 98" in reason or "in use" in reason:
            reason = "the port is in use (another router?); choose another with -l"
        parser.exit(1, f"{parser.prog}: error: cannot listen on {', '.join(listen)}: {reason}\n")
    node = Node("router", s, session=session, sections=["router"])
    warning = exposure_warning(listen or _config_listen(s))
    if warning:
        print(warning, file=sys.stderr, flush=True)
    node.log.info(
        "router listening on %s", ", ".join(listen) or f"the endpoints of {s.zenoh.config}"
    )
    return node.run()
