"""`python -m services.monitor` in a checkout (compose files that name `services.*`): runs evplanner.services.monitor."""

from evplanner.services.monitor import main

if __name__ == "__main__":
    raise SystemExit(main())
