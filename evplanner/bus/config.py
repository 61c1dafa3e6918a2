"""Zenoh configuration: loopback only and no multicast scouting unless the user says otherwise.

Services are Zenoh clients of one router. `--connect`/`--listen` flags or the environment
variables `EVPLANNER_ZENOH_CONNECT` / `EVPLANNER_ZENOH_LISTEN` (comma-separated endpoints) put
services on other hosts.

Shared memory: `transport/shared_memory/enabled` (on by default in Zenoh 1.10) is set from
`EVP_SHM` (`1`, the default, or `0`) in router and client configs alike, so one switch turns the
whole host's shared-memory transport off for a comparison. Zenoh's own implicit copy of every
payload above 3 KB into a 16 MB pool (`transport/shared_memory/transport_optimization`, also on by
default) is turned off: the node decides what goes through shared memory (its own threshold and
pool, `evplanner.bus.node`), so the benchmark's "with" and "without" differ in exactly that.
"""

from __future__ import annotations

import json
import os
import re

from evplanner.errors import ConfigError, InfrastructureError

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
CONNECT_ENV = "EVPLANNER_ZENOH_CONNECT"
LISTEN_ENV = "EVPLANNER_ZENOH_LISTEN"
SHM_ENV = "EVP_SHM"
"""`0` turns shared-memory transport off (sessions, and the node's shared-memory puts)."""


_IP_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")
_HOST_PORT = re.compile(r"^(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


def check_endpoint(endpoint: str) -> str:
    """`tcp/127.0.0.1:7447` and the like (Zenoh's `<protocol>/<address>`), or a one-line ConfigError."""
    proto, sep, rest = endpoint.partition("/")
    address = re.split(r"[?#]", rest, maxsplit=1)[0]
    if not sep or not address:
        raise ConfigError(f"bad Zenoh endpoint {endpoint!r}: expected <protocol>/<address>, e.g. {DEFAULT_ROUTER}")
    if proto in _IP_PROTOCOLS:
        m = _HOST_PORT.match(address)
        if m is None or not 0 < int(m.group(2)) < 65536:
            raise ConfigError(f"bad Zenoh endpoint {endpoint!r}: expected {proto}/<host>:<port 1-65535>")
    elif proto not in ("unixsock-stream", "unixpipe", "vsock", "serial"):
        raise ConfigError(f"bad Zenoh endpoint {endpoint!r}: unknown protocol {proto!r} (tcp, udp, tls, quic, ws, unixsock-stream, ...)")
    return endpoint


INSECURE_ENV = "EVP_INSECURE"
"""`1`: let the router listen off loopback without TLS and authentication (it warns)."""
_LOOPBACK = re.compile(r"^(127\.\d{1,3}\.\d{1,3}\.\d{1,3}|\[::1\]|localhost)$")


def is_loopback(endpoint: str) -> bool:
    """Whether an endpoint can only be reached from this host (loopback IP, `localhost`, a local socket)."""
    proto, _, rest = check_endpoint(endpoint).partition("/")
    if proto not in _IP_PROTOCOLS:
        return proto in ("unixsock-stream", "unixpipe")
    host = _HOST_PORT.match(re.split(r"[?#]", rest, maxsplit=1)[0]).group(1)
    return bool(_LOOPBACK.match(host))


def check_exposure(listen: list[str], insecure: bool | None = None) -> list[str]:
    """Refuse a listening endpoint other hosts can reach: this bus has no TLS or authentication
    yet, so anyone on the network could put commands on it. `insecure` (None: `EVP_INSECURE`)
    allows it; the warnings to log are returned."""
    exposed = [e for e in listen if not is_loopback(e)]
    if not exposed:
        return []
    allowed = insecure if insecure is not None else os.environ.get(INSECURE_ENV, "").strip().lower() in ("1", "true", "yes", "on")
    if not allowed:
        raise ConfigError(f"refusing to listen on {', '.join(exposed)}: not loopback, and the bus has no TLS or authentication "
                          f"(pass --insecure or set {INSECURE_ENV}=1 to listen there anyway)")
    return [f"listening on {', '.join(exposed)} without TLS or authentication: anyone who reaches it can publish on the bus"]


def _split(text: str | None) -> list[str]:
    return [check_endpoint(e.strip()) for e in (text or "").split(",") if e.strip()]


def connect_endpoints(flag: str | None = None) -> list[str]:
    return _split(flag) or _split(os.environ.get(CONNECT_ENV)) or [DEFAULT_ROUTER]


def listen_endpoints(flag: str | None = None) -> list[str]:
    return _split(flag) or _split(os.environ.get(LISTEN_ENV)) or [DEFAULT_ROUTER]


def shm_enabled(flag: bool | None = None) -> bool:
    """`flag` if given, else `EVP_SHM` (unset: on); any other value than 1/0 is a ConfigError."""
    if flag is not None:
        return bool(flag)
    value = os.environ.get(SHM_ENV, "1").strip().lower()
    if value in ("1", "true", "on", "yes", ""):
        return True
    if value in ("0", "false", "off", "no"):
        return False
    raise ConfigError(f"{SHM_ENV}={value!r}: expected 1 (shared memory on, the default) or 0 (off)")


CLIENT_CONNECT_TIMEOUT_S = 10.0
"""How long a client session tries to reach its router before giving up (services started next to
a router that is still starting need a few seconds)."""


def zenoh_config(
    mode: str,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    connect_timeout_s: float = CLIENT_CONNECT_TIMEOUT_S,
    shm: bool | None = None,
):
    """`shm`: shared-memory transport on this session's links (None: from `EVP_SHM`)."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("connect/endpoints", json.dumps([check_endpoint(e) for e in connect or []]))
    c.insert_json5("listen/endpoints", json.dumps([check_endpoint(e) for e in listen or []]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", json.dumps(shm_enabled(shm)))
    c.insert_json5("transport/shared_memory/transport_optimization/enabled", "false")
    if mode == "client":
        c.insert_json5("connect/timeout_ms", str(int(connect_timeout_s * 1000)))
    return c


def open_client(connect: list[str], connect_timeout_s: float = CLIENT_CONNECT_TIMEOUT_S, shm: bool | None = None):
    """A client session of the router at `connect`; an unreachable router is one clear error."""
    import zenoh

    try:
        return zenoh.open(zenoh_config("client", connect=connect, connect_timeout_s=connect_timeout_s, shm=shm))
    except zenoh.ZError as e:
        if "Unable to connect" not in str(e):
            raise InfrastructureError(f"cannot open a Zenoh session to {', '.join(connect)}: {str(e).split(' at /')[0]}") from None
        raise InfrastructureError(
            f"no Zenoh router at {', '.join(connect)} (start one with `evplanner up` or `python -m services.router`)"
        ) from None
