"""The Zenoh router: a Python session in router mode (no zenohd binary exists here)."""

from __future__ import annotations

import socket

from evplanner.bus.config import check_exposure, zenoh_config


def open_router(listen: list[str], shm: bool | None = None, insecure: bool | None = None):
    """`shm`: accept and forward shared-memory payloads from local clients (None: `EVP_SHM`).
    `insecure`: allow listening off loopback (None: `EVP_INSECURE`; `check_exposure`)."""
    import logging

    import zenoh

    from evplanner.errors import InfrastructureError

    for warning in check_exposure(listen, insecure):
        logging.getLogger("evplanner.router").warning(warning)
    try:
        return zenoh.open(zenoh_config("router", listen=listen, shm=shm))
    except zenoh.ZError as e:
        raise InfrastructureError(f"cannot start a Zenoh router on {', '.join(listen)}: {str(e).split(' at /')[0]}") from None


def free_loopback_endpoint() -> str:
    """A TCP endpoint on a free loopback port (for tests and private pipelines)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"
