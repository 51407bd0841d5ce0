"""odos's own exception types (no dependencies: every layer may raise them)."""


class OdosError(Exception):
    """Base of odos's own errors."""


class ConfigError(OdosError):
    """Invalid configuration: raised before any Zenoh session opens. The message names the key."""
