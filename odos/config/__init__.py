"""Configuration: Settings composing every section, the one loader (defaults < TOML < env <
flags, with where each value came from), the command-line flags, and TOML out. Pure: no
middleware."""

from ..errors import ConfigError, OdosError
from .loader import (
    LoadedConfig,
    OneLineArgumentParser,
    add_config_arguments,
    all_keys,
    config_from_args,
    declared_fields,
    declared_parameters,
    describe,
    description_of,
    flags_from_args,
    load_config,
)
from .parameters import (
    ENV_ALIASES,
    RENAMED,
    SECTIONS,
    TOP_LEVEL,
    EncoderBridgeParameters,
    FramesParameters,
    JointStatesParameters,
    RouterParameters,
    Settings,
    TfTreeParameters,
    ZenohParameters,
)
from .toml_out import to_toml

__all__ = [
    "ConfigError",
    "OdosError",
    "LoadedConfig",
    "OneLineArgumentParser",
    "add_config_arguments",
    "all_keys",
    "config_from_args",
    "declared_fields",
    "declared_parameters",
    "describe",
    "description_of",
    "flags_from_args",
    "load_config",
    "ENV_ALIASES",
    "SECTIONS",
    "TOP_LEVEL",
    "RENAMED",
    "EncoderBridgeParameters",
    "FramesParameters",
    "JointStatesParameters",
    "RouterParameters",
    "Settings",
    "TfTreeParameters",
    "ZenohParameters",
    "to_toml",
]
