"""`python -m services.sensor` in a checkout (compose files that name `services.*`): runs evplanner.services.sensor."""

from evplanner.services.sensor import main

if __name__ == "__main__":
    raise SystemExit(main())
