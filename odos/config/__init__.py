"""Configuration: Settings composing every section, the one loader (defaults < TOML < env <
flags, with where each value came from), the command-line flags, and TOML out. Pure: no
middleware."""

from ..errors import ConfigError, OdosError
from .loader import (
    LIVE_PARAMETERS,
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
    not_live_reason,
    with_value,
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
from .toml_out import parameters_to_toml, to_toml

__all__ = [
    "ConfigError",
    "OdosError",
    "LoadedConfig",
    "OneLineArgumentParser",
    "add_config_arguments",
    "all_keys",
    "config_from_args",
    "declared_fields",
    "LIVE_PARAMETERS",
    "declared_parameters",
    "not_live_reason",
    "with_value",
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
    "parameters_to_toml",
    "to_toml",
]
