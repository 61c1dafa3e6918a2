"""viewer: mirror the run into Rerun, live (--grpc URL) and/or to a file (--save run.rrd). Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main

if __name__ == "__main__":
    raise SystemExit(main("viewer"))
