"""monitor: per-flight detection latency summaries in the log. Options: `--help`; definition: evplanner/io/monitor.py."""

from evplanner.runtime.services import main as run


def main(argv=None) -> int:
    return run("monitor", argv)


if __name__ == "__main__":
    raise SystemExit(main())
