"""The node runtime on Zenoh: sessions, keys, QoS, typed inputs and outputs, liveliness."""

from evplanner.bus.config import DEFAULT_ROUTER, connect_endpoints, listen_endpoints, zenoh_config
from evplanner.bus.keys import alive_key, key, run_prefix, suffix_of
from evplanner.bus.node import Event, Node

__all__ = [
    "DEFAULT_ROUTER",
    "Event",
    "Node",
    "alive_key",
    "connect_endpoints",
    "key",
    "listen_endpoints",
    "run_prefix",
    "suffix_of",
    "zenoh_config",
]
