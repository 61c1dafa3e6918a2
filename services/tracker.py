"""`python -m services.tracker` in a checkout (compose files that name `services.*`): runs evplanner.services.tracker."""

from evplanner.services.tracker import main

if __name__ == "__main__":
    raise SystemExit(main())
