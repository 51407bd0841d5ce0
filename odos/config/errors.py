"""Exception types of the runtime."""


class OdosError(Exception):
    """Base of odos's own errors."""


class ConfigError(OdosError):
    """Invalid configuration: raised before any Zenoh session opens. The message names the key."""
