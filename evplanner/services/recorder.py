"""recorder: every stream of the run to MCAP (split by flight or size, .part until finished). Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main as run


def main(argv=None) -> int:
    return run("recorder", argv)


if __name__ == "__main__":
    raise SystemExit(main())
