"""`python -m services.router` in a checkout (compose files that name `services.*`): runs evplanner.services.router."""

from evplanner.services.router import main

if __name__ == "__main__":
    raise SystemExit(main())
