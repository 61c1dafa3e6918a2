"""pgnn: the velocity models as a Zenoh queryable (evp/<run>/pgnn/speed). Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main as run


def main(argv=None) -> int:
    return run("pgnn", argv)


if __name__ == "__main__":
    raise SystemExit(main())
