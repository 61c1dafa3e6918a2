"""`python -m services.controller` in a checkout (compose files that name `services.*`): runs evplanner.services.controller."""

from evplanner.services.controller import main

if __name__ == "__main__":
    raise SystemExit(main())
