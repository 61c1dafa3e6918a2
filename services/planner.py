"""planner: the gate's motion from ground truth (oracle) or from EV/depth detections, Algorithm 1, the feasible minimum-jerk flight. In: state, detections, resets, acks. Out: trajectory, acks."""

import msgspec

from evplanner.bus.service import main_for
from evplanner.config import TRACKERS
from evplanner.nodes.serve import role_spec


def _options(p):
    p.add_argument("--mode", choices=TRACKERS, default=None, help="fly on this tracker whatever each reset asks for (default: the reset's)")


def _mode(args, config):
    return config if args.mode is None else msgspec.structs.replace(config, tracker=args.mode)


SPEC = role_spec("planner", __doc__, _options, override=_mode)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
