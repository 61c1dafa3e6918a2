"""Typed errors: the CLI turns each into one line and a non-zero exit."""


class EvplannerError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(EvplannerError, ValueError):
    """A parameter or argument is out of its valid range."""


class InfeasibleError(EvplannerError):
    """No trajectory within limits exists for the request."""


class BadMessage(EvplannerError):
    """A message decoded but its content is unusable (wrong shape, out-of-range data): the
    service logs the reason with the key and drops it."""
