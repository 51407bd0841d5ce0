"""The only place in the library that imports zenoh: the session helper, Node (typed pub/sub,
liveliness, counters, signals, clean shutdown), service_main, ServiceGroup and the router."""

from .node import (
    PUBLISHER_OPTIONS,
    LocalBus,
    Node,
    TypedPublisher,
    query_parameters,
    run_nodes,
    setup_logging,
)
from .processes import (
    ProcessGroupError,
    Respawner,
    ServiceGroup,
    alive,
    endpoint_address,
    exposure_warning,
    port_in_use,
    terminate,
)
from .ros2 import subscribe_wheel_speeds
from .service import load_or_exit, service_main, service_parser
from .session import open_session, zenoh_config, zenoh_reason

__all__ = [
    "PUBLISHER_OPTIONS",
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
