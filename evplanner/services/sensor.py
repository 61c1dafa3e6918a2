"""sensor: a camera on the sim's frames, `--kind events` (ESIM-style event camera) or `--kind depth` (depth camera); the kinds are the rows of evplanner/trackers.py. Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main as run


def main(argv=None) -> int:
    return run("sensor", argv)


if __name__ == "__main__":
    raise SystemExit(main())
