"""container: localisation, tf_tree and joint_states as components of one process, like a ROS 2
component container with intra-process communication.

Each component is the service's own ``setup`` on its own Node (its own counters, liveliness
token, info queryable and lock), all on one Zenoh session and one LocalBus: odom goes from
localisation to tf_tree and joint_states as a Struct in the same thread (no encode, no decode,
no router hop, no wake-up), and is still published through Zenoh for every other process. With
``localisation.namespaces`` (a fleet), tf_tree and joint_states run once per robot.

Components are loaded by name, as a ROS 2 container loads its plugins: this process is a
loader, it imports no service statically. Separate processes stay the default of ``odos up``
(a crash or a stuck handler takes down one service); ``odos up --compose`` runs this.

    python -m services.container -e tcp/127.0.0.1:7447 [--components localisation,tf_tree]
"""

from __future__ import annotations

import importlib
import sys

import msgspec

from odos.config import ConfigError
from odos.runtime import (
    LocalBus,
    Node,
    load_or_exit,
    open_session,
    open_waiting_for_router,
    run_nodes,
    service_parser,
)

COMPONENTS = ("localisation", "tf_tree", "joint_states")
#: the components that serve every robot of localisation.namespaces in one node themselves
FLEET_AWARE = ("localisation",)


def main(argv=None) -> int:
    parser = service_parser(
        "container",
        ["kinematics", "frames", "localisation", "tf_tree", "joint_states", "ros2"],
        "Run localisation, tf_tree and joint_states in one process (intra-process odom).",
        "python -m services.container -e tcp/127.0.0.1:7447",
    )
    parser.add_argument(
        "--components",
        default=",".join(COMPONENTS),
        help=f"which components, comma separated (default {','.join(COMPONENTS)})",
    )
    argv = list(sys.argv[1:] if argv is None else argv)
    names = parser.parse_known_args(argv)[0].components.split(",")
    unknown = [n for n in names if n not in COMPONENTS]
    if unknown or not names:
        parser.exit(
            2,
            f"{parser.prog}: error: --components: {','.join(unknown) or 'none'} "
            f"(one or more of {', '.join(COMPONENTS)})\n",
        )
    loaded = load_or_exit(parser, argv)
    settings = loaded.settings
    # a client whose router is not up waits for it, as every service does (it exited 1: a
    # router restarting under odos up --compose counted as the container's crash)
    session, code = open_waiting_for_router(
        parser.prog,
        settings,
        lambda: open_session(
            settings.zenoh, timestamping=settings.ros2.format != "off", ns=settings.ns
        ),
    )
    if code is not None:
        if session is not None:
            session.close()
        return code
    bus = LocalBus(session)
    nodes: list[Node] = []
    robots = settings.localisation.robots or [settings.ns]
    try:
        for name in names:
            setup = importlib.import_module(f"services.{name}.service").setup
            for ns in [settings.ns] if name in FLEET_AWARE else robots:
                node = Node(name, msgspec.structs.replace(settings, ns=ns), session, bus=bus)
                nodes.append(node)
                if setup(node) is not None:
                    raise ValueError(f"{name}: a component must not need a main loop")
    except (ConfigError, ValueError, OSError) as exc:
        for node in nodes:
            node.close()
        bus.close()
        session.close()
        parser.exit(2, f"{parser.prog}: error: {exc}\n")
    try:
        return run_nodes(nodes, process="container")
    finally:
        bus.close()
        if not session.is_closed():
            session.close()
