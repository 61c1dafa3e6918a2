"""tracker: the gate tracker, `--kind ev` (spiking network, depth fusion) or `--kind depth`; the kinds are the rows of evplanner/trackers.py. Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main as run


def main(argv=None) -> int:
    return run("tracker", argv)


if __name__ == "__main__":
    raise SystemExit(main())
