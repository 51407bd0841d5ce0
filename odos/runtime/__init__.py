"""The only place in the library that imports zenoh: the session helper, Node (typed pub/sub,
liveliness, counters, signals, clean shutdown), service_main, ServiceGroup and the router."""

from .node import (
    LATCHED_PUBLISHER_OPTIONS,
    PUBLISHER_OPTIONS,
    LocalBus,
    Node,
    TypedPublisher,
    answering,
    health_path,
    process_health_path,
    query_parameters,
    run_nodes,
    setup_logging,
    source_of,
)
from .processes import (
    ProcessGroupError,
    Respawner,
    ServiceGroup,
    alive,
    die_with_parent,
    endpoint_address,
    exposure_warning,
    port_in_use,
    terminate,
)
from .ros2 import subscribe_wheel_speeds
from .service import load_or_exit, service_main, service_parser
from .session import open_session, zenoh_config, zenoh_reason

__all__ = [
    "LATCHED_PUBLISHER_OPTIONS",
    "PUBLISHER_OPTIONS",
    "answering",
    "health_path",
    "process_health_path",
    "source_of",
    "LocalBus",
    "Node",
    "run_nodes",
    "TypedPublisher",
    "query_parameters",
    "setup_logging",
    "ProcessGroupError",
    "Respawner",
    "ServiceGroup",
    "alive",
    "die_with_parent",
    "endpoint_address",
    "exposure_warning",
    "port_in_use",
    "terminate",
    "subscribe_wheel_speeds",
    "load_or_exit",
    "service_main",
    "service_parser",
    "open_session",
    "zenoh_config",
    "zenoh_reason",
]
