"""controller: Lee geometric tracking. Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main

if __name__ == "__main__":
    raise SystemExit(main("controller"))
