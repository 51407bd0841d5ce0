"""The runtime every service shares: parameters, config loader, Zenoh session, Node."""

from .config import (LoadedConfig, OneLineArgumentParser, add_config_arguments, config_from_args, describe,
                     flags_from_args, load_config)
from .errors import ConfigError, OdosError
from .node import Node, TypedPublisher, query_parameters, setup_logging
from .parameters import SECTIONS, Settings
from .processes import alive, terminate
from .session import open_session, zenoh_config

__all__ = [
    "query_parameters", "OneLineArgumentParser", "LoadedConfig", "add_config_arguments", "config_from_args", "describe", "flags_from_args",
    "load_config", "ConfigError", "OdosError", "Node", "TypedPublisher", "setup_logging",
    "SECTIONS", "Settings", "alive", "terminate", "open_session", "zenoh_config",
]

from .service import load_or_exit, service_main, service_parser  # noqa: E402

__all__ += ["load_or_exit", "service_main", "service_parser"]
