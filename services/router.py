"""router: Zenoh in router mode, on loopback by default (--listen / EVPLANNER_ZENOH_LISTEN)."""

import argparse
import signal
import threading

from evplanner.bus.config import listen_endpoints
from evplanner.bus.keys import alive_key
from evplanner.bus.router import open_router


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="services.router", description=__doc__)
    p.add_argument("--listen", default=None, help="endpoint(s), comma-separated (default tcp/127.0.0.1:7447)")
    p.add_argument("--run", default="default", help="run id whose liveliness space the router marks itself in")
    args = p.parse_args(argv)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    session = open_router(listen_endpoints(args.listen))
    token = session.liveliness().declare_token(alive_key(args.run, "router"))
    try:
        stop.wait()
    finally:
        token.undeclare()
        session.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
