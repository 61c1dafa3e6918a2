"""event_sensor: `python -m evplanner.services.sensor --kind events` by the service's own name, so a compose file may name either module. Options: `--help`."""

import sys

from evplanner.services.sensor import main

if __name__ == "__main__":
    raise SystemExit(main(["--kind", "events", *sys.argv[1:]]))
