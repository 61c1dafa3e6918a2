"""`python -m services.sim` in a checkout (compose files that name `services.*`): runs evplanner.services.sim."""

from evplanner.services.sim import main

if __name__ == "__main__":
    raise SystemExit(main())
