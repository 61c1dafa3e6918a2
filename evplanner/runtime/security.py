"""The access control of a run, from the dataflow table: who may put on which stream.

Each service of the table owns its outputs (`Service.streams`); `client` (the flight client and
every command-line session without a certificate of its own) owns what the flight client puts:
the resets and its aborts; `observer` (`topic list|echo|hz`, `alive`) owns nothing and may only
look. `evplanner.bus.acl` turns that into Zenoh's `access_control`.
"""

from __future__ import annotations

from evplanner.bus.acl import run_acl
from evplanner.bus.config import CLIENT_IDENTITY, OBSERVER_IDENTITY, Security
from evplanner.dataflow.graph import TABLE

QUERYABLES = {"pgnn": ("pgnn/speed",)}
"""Query keys a service answers besides its `status/<service>` (`runtime/services.py`)."""
CLIENT_OUTPUTS = ("ctl/reset", "sim/outcome")
"""What the flight client publishes (`evplanner.runtime.pipeline.client_node`): resets, and an
outcome when it aborts a flight."""


IDENTITIES_THAT_LOOK = (OBSERVER_IDENTITY,)


def identities() -> list[str]:
    """Every identity of a run that `evplanner certs` makes a certificate and user for."""
    return [*stream_owners(), *IDENTITIES_THAT_LOOK]


def stream_owners() -> dict[str, tuple[str, ...]]:
    """Service -> the streams it may put on (its outputs in the dataflow table), and the client's."""
    owners = {s.name: tuple(s.streams["outputs"]) for s in TABLE if s.name != "router"}
    owners[CLIENT_IDENTITY] = CLIENT_OUTPUTS
    return owners


def router_acl(run_id: str, security: Security | None = None) -> dict | None:
    """The router's `access_control` for `run_id` on a secured bus (None: TLS and authentication
    both off, so there is no identity to tell services apart by)."""
    security = Security.from_env() if security is None else security
    if not security.on:
        return None
    if security.auth:
        users = security.users()
        if not any(u.endswith(f".{run_id}") for u in users):
            runs = sorted({u.split(".", 1)[1] for u in users if "." in u})
            from evplanner.errors import ConfigError

            raise ConfigError(f"{security.auth_file} has no user of run {run_id!r} (it has {', '.join(runs) or 'none'}): "
                              f"`evplanner certs --run {run_id}` makes them")
    return run_acl(run_id, stream_owners(), queryables=QUERYABLES, observers=IDENTITIES_THAT_LOOK, cert_names=security.tls, usernames=security.auth)
