"""`python -m services.recorder` in a checkout (compose files that name `services.*`): runs evplanner.services.recorder."""

from evplanner.services.recorder import main

if __name__ == "__main__":
    raise SystemExit(main())
