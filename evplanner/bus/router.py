"""The Zenoh router: a Python session in router mode (no zenohd binary exists here)."""

from __future__ import annotations

import socket

from evplanner.bus.config import Security, check_exposure, zenoh_config


def open_router(listen: list[str], shm: bool | None = None, insecure: bool | None = None, acl: dict | None = None,
                security: Security | None = None):
    """`shm`: accept and forward shared-memory payloads from local clients (None: `EVP_SHM`).
    `insecure`: allow listening off loopback without TLS and authentication (None:
    `EVP_INSECURE`; `check_exposure`). `security` (None: `EVP_TLS_DIR`, `EVP_AUTH_FILE`): TLS
    and user/password; `acl`: its access control (`evplanner.bus.acl.run_acl`)."""
    import logging

    import zenoh

    from evplanner.errors import InfrastructureError

    security = Security.from_env() if security is None else security
    for warning in check_exposure(listen, insecure, security):
        logging.getLogger("evplanner.router").warning(warning)
    try:
        return zenoh.open(zenoh_config("router", listen=listen, shm=shm, security=security, acl=acl))
    except zenoh.ZError as e:
        raise InfrastructureError(f"cannot start a Zenoh router on {', '.join(listen)}: {str(e).split(' at /')[0]}") from None


def free_loopback_endpoint(tls: bool | None = None) -> str:
    """An endpoint on a free loopback port (for tests and private pipelines): TCP, or TLS when
    `tls` (None: when `EVP_TLS_DIR` turns TLS on)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    tls = Security.from_env().tls if tls is None else tls
    return f"{'tls' if tls else 'tcp'}/127.0.0.1:{port}"
