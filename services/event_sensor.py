"""event_sensor: ESIM-style event camera on the sim's intensity frames. Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main

if __name__ == "__main__":
    raise SystemExit(main("event_sensor"))
