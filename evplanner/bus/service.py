"""What every service process shares: its command line, signals, logging, and a clean close.

A service module declares a `ServiceSpec` (its streams and its serve loop) and calls
`main_for(SPEC)`; the same spec runs it as a thread inside `evplanner fly`.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from evplanner.bus.config import connect_endpoints
from evplanner.bus.node import Node
from evplanner.bus.sched import apply_niceness
from evplanner.errors import ConfigError, EvplannerError


@dataclass(frozen=True)
class ServiceSpec:
    name: str
    serve: Callable[[Node, argparse.Namespace], None]
    inputs: Sequence[str] = ()
    latest: Sequence[str] = ()
    outputs: Sequence[str] = ()
    raw: Sequence[str] = ()
    add_options: Callable[[argparse.ArgumentParser], None] = field(default=lambda p: None)
    doc: str = ""
    resolve: Callable[[argparse.Namespace], "ServiceSpec"] | None = None
    """For a module that runs one of several nodes (`tracker --kind ev`): the spec its options pick."""
    nice: int = 0
    """Its process's scheduling niceness (`dataflow.graph.Service.nice`), which it takes itself
    at start (`bus.sched.apply_niceness`) however it was launched."""
    prepare: Callable[[], None] | None = None
    """Run before the node goes on the bus (before its liveliness token says it is up): one-time
    costs such as imports and compiled kernels, so that "up" means ready to fly."""

    def resolved(self, args: argparse.Namespace) -> "ServiceSpec":
        return self.resolve(args) if self.resolve is not None else self

    def node(self, run_id: str, connect: list[str] | None) -> Node:
        """The service's node. On a secured bus (`EVP_TLS_DIR`) a service without its own
        certificate and user is refused here: as the generic `client` the access control would
        drop its puts silently, and the flight would stall with no word of why."""
        from evplanner.bus.config import CLIENT_IDENTITY, Security

        security = Security.from_env()
        if security.on and security.identity(self.name, run_id) == CLIENT_IDENTITY:
            raise ConfigError(f"service {self.name}: no certificate or user {self.name}.{run_id} in {security.tls_dir or security.auth_file} "
                              f"(make them with `evplanner certs --run {run_id}`)")
        return Node(self.name, run_id, self.inputs, self.latest, self.outputs, self.raw, connect=connect)

    def parser(self) -> argparse.ArgumentParser:
        p = argparse.ArgumentParser(prog=f"evplanner.services.{self.name}", description=self.doc)
        p.add_argument("--run", default="default", help="run id: the key namespace evp/<run>/...")
        p.add_argument("--connect", default=None, help="router endpoint(s), comma-separated (env EVPLANNER_ZENOH_CONNECT)")
        p.add_argument("--log-level", default="INFO")
        self.add_options(p)
        return p


PARENT_ENV = "EVPLANNER_PARENT_PID"


def _watch_parent(node: Node, parent_pid: int) -> None:
    """Stop the service when the process that started it is gone (we were re-parented)."""
    while not node.stopping:
        if os.getppid() != parent_pid:
            node.log.warning("parent %d is gone: stopping", parent_pid)
            node.stop()
            return
        time.sleep(0.5)


def main_for(spec: ServiceSpec, argv: Sequence[str] | None = None) -> int:
    args = spec.parser().parse_args(argv)
    spec = spec.resolved(args)
    logging.basicConfig(level=args.log_level.upper(), format=f"%(asctime)s {spec.name} %(levelname)s %(message)s", stream=sys.stderr)
    try:
        node = spec.node(args.run, connect_endpoints(args.connect))
    except EvplannerError as e:
        logging.getLogger(spec.name).error("%s", e)
        return 2
    apply_niceness(spec.nice, logging.getLogger(spec.name))
    signal.signal(signal.SIGTERM, lambda *_: node.stop())
    signal.signal(signal.SIGINT, lambda *_: node.stop())
    if os.environ.get(PARENT_ENV, "").isdigit():
        threading.Thread(target=_watch_parent, args=(node, int(os.environ[PARENT_ENV])), daemon=True).start()
    try:
        if spec.prepare is not None:
            spec.prepare()
        with node:
            spec.serve(node, args)
    except EvplannerError as e:
        logging.getLogger(spec.name).error("%s", e)
        return 2
    return 0
