"""`python -m services.pgnn` in a checkout (compose files that name `services.*`): runs evplanner.services.pgnn."""

from evplanner.services.pgnn import main

if __name__ == "__main__":
    raise SystemExit(main())
