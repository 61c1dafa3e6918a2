"""sim: the PyBullet world. Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main as run


def main(argv=None) -> int:
    return run("sim", argv)


if __name__ == "__main__":
    raise SystemExit(main())
