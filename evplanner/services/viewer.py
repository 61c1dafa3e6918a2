"""viewer: mirror the run into Rerun, live (--grpc URL) and/or to a file (--save run.rrd). Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main as run


def main(argv=None) -> int:
    return run("viewer", argv)


if __name__ == "__main__":
    raise SystemExit(main())
