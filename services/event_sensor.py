"""event_sensor: `python -m services.sensor --kind events` by the service's own name, so a compose file may name either module. Options: `--help`."""

import sys

from evplanner.runtime.services import main

if __name__ == "__main__":
    raise SystemExit(main("sensor", ["--kind", "events", *sys.argv[1:]]))
