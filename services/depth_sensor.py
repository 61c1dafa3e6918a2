"""depth_sensor: depth camera (rate, readout delay, range limits, noise) on the sim's depth. Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main

if __name__ == "__main__":
    raise SystemExit(main("depth_sensor"))
