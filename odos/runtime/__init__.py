"""The only place in the library that imports zenoh: the session helper, Node (typed pub/sub,
liveliness, counters, signals, clean shutdown), service_main, ServiceGroup (and its fork server)
and the router."""

from typing import TYPE_CHECKING

from .._lazy import lazy_exports

if TYPE_CHECKING:  # the names a type checker and a reader see; loaded on first use
    from .forkserver import ForkedProcess, ForkServer, ForkServerError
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
        served_namespaces,
        setup_logging,
        source_of,
    )
    from .processes import (
        KILLED_FROM_OUTSIDE,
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
    from .service import load_or_exit, open_waiting_for_router, service_main, service_parser
    from .session import open_session, zenoh_config, zenoh_reason
    from .signals import stop_on_signals

__getattr__ = lazy_exports(
    __name__,
    {
        "ForkedProcess": "forkserver",
        "ForkServer": "forkserver",
        "ForkServerError": "forkserver",
        "LATCHED_PUBLISHER_OPTIONS": "node",
        "PUBLISHER_OPTIONS": "node",
        "LocalBus": "node",
        "Node": "node",
        "TypedPublisher": "node",
        "answering": "node",
        "health_path": "node",
        "process_health_path": "node",
        "query_parameters": "node",
        "run_nodes": "node",
        "served_namespaces": "node",
        "setup_logging": "node",
        "source_of": "node",
        "KILLED_FROM_OUTSIDE": "processes",
        "ProcessGroupError": "processes",
        "Respawner": "processes",
        "ServiceGroup": "processes",
        "alive": "processes",
        "die_with_parent": "processes",
        "endpoint_address": "processes",
        "exposure_warning": "processes",
        "port_in_use": "processes",
        "terminate": "processes",
        "subscribe_wheel_speeds": "ros2",
        "load_or_exit": "service",
        "open_waiting_for_router": "service",
        "service_main": "service",
        "service_parser": "service",
        "open_session": "session",
        "zenoh_config": "session",
        "zenoh_reason": "session",
        "stop_on_signals": "signals",
    },
)

__all__ = [
    "ForkedProcess",
    "ForkServer",
    "ForkServerError",
    "LATCHED_PUBLISHER_OPTIONS",
    "PUBLISHER_OPTIONS",
    "answering",
    "health_path",
    "process_health_path",
    "source_of",
    "LocalBus",
    "Node",
    "run_nodes",
    "served_namespaces",
    "TypedPublisher",
    "query_parameters",
    "setup_logging",
    "KILLED_FROM_OUTSIDE",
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
    "open_waiting_for_router",
    "service_main",
    "service_parser",
    "open_session",
    "zenoh_config",
    "zenoh_reason",
    "stop_on_signals",
]
