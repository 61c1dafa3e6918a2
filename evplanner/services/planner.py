"""planner: gate motion, Algorithm 1, t_traj from the velocity model, the feasible minimum-jerk flight. Options: `--help`; definition: evplanner/runtime/services.py."""

from evplanner.runtime.services import main as run


def main(argv=None) -> int:
    return run("planner", argv)


if __name__ == "__main__":
    raise SystemExit(main())
