"""Typed errors: the CLI turns each into one line and its exit code (see `EXIT_CODES`)."""

EXIT_CODES = {0: "success", 1: "the flight failed (not through the gate, collided, timed out), or a replay or check found a difference", 2: "usage or configuration error",
              3: "infrastructure error (no router, a service died or rejected the flight, the pipeline stalled)",
              4: "realtime: the flight fell behind (a tick later than a camera period, or a drop at any stage; fly --strict, bench realtime)"}


class EvplannerError(Exception):
    """Base class of every error this package raises on purpose."""

    exit_code = 2


class ConfigError(EvplannerError, ValueError):
    """A parameter or argument is out of its valid range."""


class InfeasibleError(EvplannerError):
    """No trajectory within limits exists for the request."""


class InfrastructureError(EvplannerError):
    """The bus or a service let the run down: no router, a dead or rejecting service, a stall."""

    exit_code = 3


class FlightAborted(InfrastructureError):
    """A flight ended before its outcome: `service` (may be "router") went away or refused it."""

    def __init__(self, reason: str, service: str | None = None):
        super().__init__(reason)
        self.reason = reason
        self.service = service


class FellBehind(EvplannerError):
    """A realtime run did not keep up (`dataflow.pacing`): its figures are not real time's."""

    exit_code = 4


class BadMessage(EvplannerError):
    """A message decoded but its content is unusable (wrong shape, out-of-range data): the
    service logs the reason with the key and drops it."""


def parse_mode(modes, value, what: str):
    """`value` as a member of the StrEnum `modes` (parsed once, where it enters: a config's
    `__post_init__`, the CLI); an unknown one is a `ConfigError` that lists the choices."""
    try:
        return modes(value)
    except ValueError:
        raise ConfigError(f"unknown {what} {value!r} (choose from {', '.join(m.value for m in modes)})") from None
