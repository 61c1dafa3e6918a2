"""Typed errors: the CLI turns each into one line and a non-zero exit."""


class EvplannerError(Exception):
    """Base class of every error this package raises on purpose."""


class ConfigError(EvplannerError, ValueError):
    """A parameter or argument is out of its valid range."""


class InfeasibleError(EvplannerError):
    """No trajectory within limits exists for the request."""
