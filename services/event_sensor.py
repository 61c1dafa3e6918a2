"""`python -m services.event_sensor`: the event camera (`evplanner.services.sensor --kind events`) under the name older compose files use. Options: `--help`."""

import sys

from evplanner.services.sensor import main

if __name__ == "__main__":
    raise SystemExit(main(["--kind", "events", *sys.argv[1:]]))
