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

Security (docs/security.md): `EVP_TLS_DIR` names the folder `evplanner certs` wrote. The router
then listens with its certificate and asks every client for one (mutual TLS); a client presents
the certificate of its service (`<service>.pem`, common name `<service>.<run>`), or `client.pem`
when its service has none (the flight client, `topic pub`, benches); the tools that only look
(`topic list|echo|hz`, `alive`) present `observer.pem`, which may only look. The folder's
`users.txt` (or `EVP_AUTH_FILE`), `user:password` a line, turns on Zenoh's user/password
authentication: the router reads it whole, a client uses its own line (user `<identity>.<run>`).
With TLS on, shared memory is off unless `EVP_SHM=1` says otherwise: a shared-memory payload goes
through /dev/shm, not through the encrypted link. The access control (who may put on what) is
built from the dataflow table by the router's caller (`evplanner.bus.acl`).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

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
TLS_DIR_ENV = "EVP_TLS_DIR"
"""The folder `evplanner certs` wrote: turns TLS (mutual) on, in routers and clients alike."""
AUTH_FILE_ENV = "EVP_AUTH_FILE"
"""The `user:password` file (default: `users.txt` in `EVP_TLS_DIR`): turns user/password authentication on."""
USERS_FILE = "users.txt"
CLIENT_IDENTITY = "client"
"""The identity of a session whose service has no certificate or user of its own."""
OBSERVER_IDENTITY = "observer"
"""The identity of the tools that only look (`evplanner topic list|echo|hz`, `alive`): the access
control lets it subscribe and ask who is alive, nothing else. `client`'s where `evplanner certs`
made no certificate or user for it (a folder made before it existed)."""
SECURE_PROTOCOLS = ("tls", "quic")
_LOOPBACK = re.compile(r"^(127\.\d{1,3}\.\d{1,3}\.\d{1,3}|\[::1\]|localhost)$")


@dataclass(frozen=True)
class Security:
    """What secures the bus: the certificate folder (TLS) and the user/password file (authentication)."""

    tls_dir: str | None = None
    auth_file: str | None = None

    @classmethod
    def from_env(cls) -> "Security":
        tls = os.environ.get(TLS_DIR_ENV, "").strip() or None
        auth = os.environ.get(AUTH_FILE_ENV, "").strip() or None
        if auth is None and tls is not None and (Path(tls) / USERS_FILE).exists():
            auth = str(Path(tls) / USERS_FILE)
        return cls(tls, auth)

    @property
    def tls(self) -> bool:
        return self.tls_dir is not None

    @property
    def auth(self) -> bool:
        return self.auth_file is not None

    @property
    def on(self) -> bool:
        return self.tls or self.auth

    def _file(self, name: str) -> str:
        path = Path(self.tls_dir) / name
        if not path.is_file():
            raise ConfigError(f"{path} is missing ({TLS_DIR_ENV}={self.tls_dir}: the folder `evplanner certs` wrote)")
        return str(path)

    def users(self) -> dict[str, str]:
        """The authentication file's `user: password` pairs (one `user:password` a line)."""
        try:
            text = Path(self.auth_file).read_text()
        except OSError as e:
            raise ConfigError(f"cannot read the user/password file {self.auth_file}: {e.strerror}") from None
        out = {}
        for n, line in enumerate(text.splitlines(), 1):
            if line.strip() and not line.lstrip().startswith("#"):
                user, sep, password = line.strip().partition(":")
                if not sep or not user or not password:
                    raise ConfigError(f"{self.auth_file}:{n}: expected user:password")
                out[user] = password
        return out

    def identity(self, service: str | None, run_id: str | None = None) -> str:
        """Which certificate and user a session of `service` presents: its own if it has one, else `client`."""
        if service and self.tls and (Path(self.tls_dir) / f"{service}.pem").exists():
            return service
        if service and not self.tls and self.auth:
            users = self.users()
            if (f"{service}.{run_id}" in users) if run_id else any(u.startswith(f"{service}.") for u in users):
                return service
        return CLIENT_IDENTITY

    def credentials(self, identity: str, run_id: str | None = None) -> tuple[str, str]:
        """(user, password) of `identity` in `run_id` (None: the one run of the file with that identity)."""
        users = self.users()
        if run_id is not None:
            user = f"{identity}.{run_id}"
            if user not in users:
                runs = sorted({u.split(".", 1)[1] for u in users if u.startswith(f"{identity}.")})
                raise ConfigError(f"no user {user!r} in {self.auth_file}" + (f" (it has run(s) {', '.join(runs)}: "
                                  f"make credentials for this run with `evplanner certs --run {run_id}`)" if runs else ""))
            return user, users[user]
        mine = [u for u in users if u.startswith(f"{identity}.")]
        if len(mine) != 1:
            raise ConfigError(f"{self.auth_file}: {'no' if not mine else 'more than one'} user {identity}.<run>; say which run")
        return mine[0], users[mine[0]]

    def runs_of(self, identity: str = CLIENT_IDENTITY) -> set[str] | None:
        """The runs `identity` may join: the `<run>` of its certificate's common name and/or of its
        users (`<identity>.<run>`), both when both are on (None: security off, any run). The access
        control admits a session to those runs' keys only (`evplanner.bus.acl`)."""
        if not self.on:
            return None
        runs: set[str] | None = None
        if self.tls:
            runs = {_common_name(self._file(f"{identity}.pem")).removeprefix(f"{identity}.")}
        if self.auth:
            mine = {u.split(".", 1)[1] for u in self.users() if u.startswith(f"{identity}.")}
            runs = mine if runs is None else runs & mine
        return runs

    def tls_listen(self) -> dict:
        """`transport/link/tls` of a router: its certificate, and the CA every client's must chain to."""
        return {"root_ca_certificate": self._file("ca.pem"), "listen_private_key": self._file("router.key"),
                "listen_certificate": self._file("router.pem"), "enable_mtls": True, "verify_name_on_connect": True}

    def tls_connect(self, identity: str) -> dict:
        """`transport/link/tls` of a client: the CA the router's certificate must chain to, and its own."""
        return {"root_ca_certificate": self._file("ca.pem"), "connect_private_key": self._file(f"{identity}.key"),
                "connect_certificate": self._file(f"{identity}.pem"), "enable_mtls": True, "verify_name_on_connect": True}


def _common_name(cert_path: str) -> str:
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    try:
        cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    except (OSError, ValueError) as e:
        raise ConfigError(f"cannot read the certificate {cert_path}: {e}") from None
    names = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(names[0].value) if names else ""


def check_client_security(connect: list[str], security: Security) -> None:
    """A client dialling `tls/` (or `quic/`) needs a certificate: without `EVP_TLS_DIR` it would
    only time out at the router's handshake, and the router's refusal says nothing of why."""
    secure = [e for e in connect if e.partition("/")[0] in SECURE_PROTOCOLS]
    if secure and not security.tls:
        raise ConfigError(f"{secure[0]} is a TLS endpoint and this session has no TLS configured ({TLS_DIR_ENV} is not set): "
                          f"set {TLS_DIR_ENV} to the folder `evplanner certs` wrote (its ca.pem and this client's certificate and key)")


def is_loopback(endpoint: str) -> bool:
    """Whether an endpoint can only be reached from this host (loopback IP, `localhost`, a local socket)."""
    proto, _, rest = check_endpoint(endpoint).partition("/")
    if proto not in _IP_PROTOCOLS:
        return proto in ("unixsock-stream", "unixpipe")
    host = _HOST_PORT.match(re.split(r"[?#]", rest, maxsplit=1)[0]).group(1)
    return bool(_LOOPBACK.match(host))


def is_secured(endpoint: str, security: Security) -> bool:
    """A TLS (or QUIC) endpoint of a router with certificates and user/password authentication."""
    return endpoint.partition("/")[0] in SECURE_PROTOCOLS and security.tls and security.auth


def check_exposure(listen: list[str], insecure: bool | None = None, security: Security | None = None) -> list[str]:
    """Refuse a listening endpoint other hosts can reach unless it is TLS with certificates and
    user/password authentication (`Security`; None: from the environment): otherwise anyone on
    the network could put commands on the bus. `insecure` (None: `EVP_INSECURE`) allows it; the
    warnings to log are returned."""
    security = Security.from_env() if security is None else security
    exposed = [e for e in listen if not is_loopback(e) and not is_secured(e, security)]
    if not exposed:
        return []
    allowed = insecure if insecure is not None else os.environ.get(INSECURE_ENV, "").strip().lower() in ("1", "true", "yes", "on")
    if not allowed:
        raise ConfigError(f"refusing to listen on {', '.join(exposed)}: not loopback, and not a tls/ endpoint with TLS and authentication "
                          f"({TLS_DIR_ENV} with the folder `evplanner certs` wrote: docs/security.md) "
                          f"(pass --insecure or set {INSECURE_ENV}=1 to listen there anyway)")
    return [f"listening on {', '.join(exposed)} without TLS or authentication: anyone who reaches it can publish on the bus"]


def _split(text: str | None) -> list[str]:
    return [check_endpoint(e.strip()) for e in (text or "").split(",") if e.strip()]


def connect_endpoints(flag: str | None = None) -> list[str]:
    return _split(flag) or _split(os.environ.get(CONNECT_ENV)) or [DEFAULT_ROUTER]


def listen_endpoints(flag: str | None = None) -> list[str]:
    return _split(flag) or _split(os.environ.get(LISTEN_ENV)) or [DEFAULT_ROUTER]


def shm_enabled(flag: bool | None = None) -> bool:
    """`flag` if given, else `EVP_SHM` (unset: on, but off when `EVP_TLS_DIR` turns TLS on: shared
    memory bypasses the encrypted link); any other value than 1/0 is a ConfigError."""
    if flag is not None:
        return bool(flag)
    value = os.environ.get(SHM_ENV, "").strip().lower()
    if value == "":
        return not os.environ.get(TLS_DIR_ENV, "").strip()
    if value in ("1", "true", "on", "yes"):
        return True
    if value in ("0", "false", "off", "no"):
        return False
    raise ConfigError(f"{SHM_ENV}={value!r}: expected 1 (shared memory on, the default) or 0 (off)")


_UNSPECIFIED = {"0.0.0.0": "127.0.0.1", "[::]": "[::1]"}


def _dialable(endpoint: str) -> str:
    """A TLS client dials `0.0.0.0` (a router's listen address, as compose.yaml passes it) as
    loopback: the router's certificate names loopback, never the unspecified address."""
    proto, _, rest = endpoint.partition("/")
    host, sep, tail = rest.rpartition(":")
    return f"{proto}/{_UNSPECIFIED[host]}{sep}{tail}" if proto in SECURE_PROTOCOLS and host in _UNSPECIFIED else endpoint


RECONNECT_RETRY = {"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 1.5}
"""A client that lost its router tries again after 0.2 s, then at most every 1 s (Zenoh's default
backs off to 4 s, and finds a router the supervisor restarted up to 6 s after it is back)."""
CLIENT_CONNECT_TIMEOUT_S = 10.0
"""How long a client session tries to reach its router before giving up (services started next to
a router that is still starting need a few seconds)."""


def zenoh_config(
    mode: str,
    connect: list[str] | None = None,
    listen: list[str] | None = None,
    connect_timeout_s: float = CLIENT_CONNECT_TIMEOUT_S,
    shm: bool | None = None,
    security: Security | None = None,
    identity: str | None = None,
    run_id: str | None = None,
    acl: dict | None = None,
):
    """`shm`: shared-memory transport on this session's links (None: from `EVP_SHM`).
    `security` (None: from the environment): TLS and user/password; a client presents the
    certificate and user of `identity` (a service name; `Security.identity`) in `run_id`.
    `acl`: a router's `access_control` (`evplanner.bus.acl`)."""
    import zenoh

    security = Security.from_env() if security is None else security
    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("connect/endpoints", json.dumps([_dialable(check_endpoint(e)) for e in connect or []]))
    c.insert_json5("listen/endpoints", json.dumps([check_endpoint(e) for e in listen or []]))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("transport/shared_memory/enabled", json.dumps(shm_enabled(shm)))
    c.insert_json5("transport/shared_memory/transport_optimization/enabled", "false")
    # A message bigger than any stream's limit is dropped while Zenoh reassembles it, before it
    # costs memory (the node refuses, with a logged reason, what passes this but not its stream's limit).
    from evplanner.bus.limits import TRANSPORT_MAX_MESSAGE_BYTES

    c.insert_json5("transport/link/rx/max_message_size", str(TRANSPORT_MAX_MESSAGE_BYTES))
    if mode == "client":
        check_client_security(connect or [], security)
        c.insert_json5("connect/timeout_ms", str(int(connect_timeout_s * 1000)))
        c.insert_json5("connect/retry", json.dumps(RECONNECT_RETRY))
    who = security.identity(identity, run_id)
    if security.tls:
        c.insert_json5("transport/link/tls", json.dumps(security.tls_listen() if mode == "router" else security.tls_connect(who)))
    if security.auth:
        if mode == "router":
            security.users()  # readable and well-formed, or one clear error
            c.insert_json5("transport/auth/usrpwd", json.dumps({"dictionary_file": str(security.auth_file)}))
        else:
            user, password = security.credentials(who, run_id)
            c.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    if acl is not None:
        c.insert_json5("access_control", json.dumps(acl))
    return c


def open_client(connect: list[str], connect_timeout_s: float = CLIENT_CONNECT_TIMEOUT_S, shm: bool | None = None,
                identity: str | None = None, run_id: str | None = None, security: Security | None = None):
    """A client session of the router at `connect`; an unreachable router is one clear error.
    `identity`/`run_id`: whose certificate and user it presents on a secured bus (`zenoh_config`)."""
    import zenoh

    security = Security.from_env() if security is None else security
    try:
        return zenoh.open(zenoh_config("client", connect=connect, connect_timeout_s=connect_timeout_s, shm=shm, security=security,
                                       identity=identity, run_id=run_id))
    except zenoh.ZError as e:
        if "Unable to connect" not in str(e):
            raise InfrastructureError(f"cannot open a Zenoh session to {', '.join(connect)}: {str(e).split(' at /')[0]}") from None
        hint = (" or it refused this session's certificate or user/password (the router's log says which)"
                if security.on or any(e.startswith("tls/") for e in connect) else "")
        raise InfrastructureError(
            f"no Zenoh router at {', '.join(connect)}{hint} (start one with `evplanner up` or `python -m evplanner.services.router`)"
        ) from None
