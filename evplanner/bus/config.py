"""Zenoh configuration: loopback only and no multicast scouting unless the user says otherwise.

Services are Zenoh clients of one router. `--connect`/`--listen` flags or the environment
variables `EVPLANNER_ZENOH_CONNECT` / `EVPLANNER_ZENOH_LISTEN` (comma-separated endpoints) put
services on other hosts.
"""

from __future__ import annotations

import json
import os

DEFAULT_ROUTER = "tcp/127.0.0.1:7447"
CONNECT_ENV = "EVPLANNER_ZENOH_CONNECT"
LISTEN_ENV = "EVPLANNER_ZENOH_LISTEN"


def _split(text: str | None) -> list[str]:
    return [e.strip() for e in (text or "").split(",") if e.strip()]


def connect_endpoints(flag: str | None = None) -> list[str]:
    return _split(flag) or _split(os.environ.get(CONNECT_ENV)) or [DEFAULT_ROUTER]


def listen_endpoints(flag: str | None = None) -> list[str]:
    return _split(flag) or _split(os.environ.get(LISTEN_ENV)) or [DEFAULT_ROUTER]


def zenoh_config(mode: str, connect: list[str] | None = None, listen: list[str] | None = None):
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    c.insert_json5("connect/endpoints", json.dumps(list(connect or [])))
    c.insert_json5("listen/endpoints", json.dumps(list(listen or [])))
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    if mode == "client":
        c.insert_json5("connect/timeout_ms", "10000")
    return c
