"""The error a bad scenario, sweep or parameter name raises (below every layer)."""


class ConfigError(ValueError):
    """A scenario or sweep file that does not validate; the message names the key."""
