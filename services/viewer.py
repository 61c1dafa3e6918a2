"""`python -m services.viewer` in a checkout (compose files that name `services.*`): runs evplanner.services.viewer."""

from evplanner.services.viewer import main

if __name__ == "__main__":
    raise SystemExit(main())
