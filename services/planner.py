"""`python -m services.planner` in a checkout (compose files that name `services.*`): runs evplanner.services.planner."""

from evplanner.services.planner import main

if __name__ == "__main__":
    raise SystemExit(main())
