"""router: Zenoh in router mode, on loopback by default (--listen / EVPLANNER_ZENOH_LISTEN); off loopback only over TLS with
authentication (EVP_TLS_DIR: docs/security.md) or with --insecure."""

import argparse
import json
import signal
import sys
import threading

from evplanner.bus.config import Security, check_exposure, listen_endpoints
from evplanner.errors import ConfigError, InfrastructureError
from evplanner.bus.keys import alive_key, check_run_id
from evplanner.bus.router import open_router


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="evplanner.services.router", description=__doc__)
    p.add_argument("--listen", default=None, help="endpoint(s), comma-separated (default tcp/127.0.0.1:7447)")
    p.add_argument("--run", default="default", help="run id whose liveliness space the router marks itself in (and, secured, the run its access control admits)")
    p.add_argument("--insecure", action="store_true", default=None,
                   help="listen off loopback without TLS and authentication (or EVP_INSECURE=1); it warns")
    p.add_argument("--check", action="store_true", help="only check the options (what `evplanner up` does before it starts anything)")
    args = p.parse_args(argv)
    try:
        from evplanner.bus.config import zenoh_config
        from evplanner.runtime.security import router_acl

        listen = listen_endpoints(args.listen)
        security = Security.from_env()
        warnings = check_exposure(listen, args.insecure, security)
        acl = router_acl(check_run_id(args.run), security)
        zenoh_config("router", listen=listen, security=security, acl=acl)  # the files it names exist and read
    except ConfigError as e:
        print(f"router: error: {e}", file=sys.stderr)
        return 2
    for w in warnings:
        print(f"router: warning: {w}", file=sys.stderr)
    if args.check:
        print(json.dumps({"listen": listen, "run": args.run}))  # for `evplanner up`, which claims them
        return 0
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        session = open_router(listen, insecure=args.insecure, acl=acl, security=security)
    except InfrastructureError as e:  # e.g. the port is taken: exit, never a router that is not listening
        print(f"router: error: {e}", file=sys.stderr)
        return 3
    token = session.liveliness().declare_token(alive_key(args.run, "router"))
    try:
        stop.wait()
    finally:
        token.undeclare()
        session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
