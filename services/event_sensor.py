"""event_sensor: `python -m services.sensor --kind events` under its old name (compose files made before the sensors shared one module). Options: `--help`."""

import sys

from evplanner.runtime.services import main

if __name__ == "__main__":
    raise SystemExit(main("sensor", ["--kind", "events", *sys.argv[1:]]))
