import sys

from evplanner.cli import main

sys.exit(main())
