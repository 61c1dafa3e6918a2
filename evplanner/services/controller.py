"""controller: Lee geometric tracking. Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main as run


def main(argv=None) -> int:
    return run("controller", argv)


if __name__ == "__main__":
    raise SystemExit(main())
