"""`python -m services.depth_sensor`: the depth camera (`evplanner.services.sensor --kind depth`) under the name older compose files use. Options: `--help`."""

import sys

from evplanner.services.sensor import main

if __name__ == "__main__":
    raise SystemExit(main(["--kind", "depth", *sys.argv[1:]]))
