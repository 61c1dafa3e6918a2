"""planner: the gate's motion from ground truth (oracle) or from EV/depth detections, Algorithm 1, t_traj from the velocity model (asks the pgnn service), the feasible minimum-jerk flight. In: state, detections, resets, acks. Out: trajectory, acks."""

import msgspec

from evplanner.bus.service import main_for
from evplanner.config import TRACKERS, Clock
from evplanner.messages import SpeedRequest
from evplanner.nodes.serve import role_spec


def _options(p):
    p.add_argument("--mode", choices=TRACKERS, default=None, help="fly on this tracker whatever each reset asks for (default: the reset's)")
    p.add_argument("--pgnn-timeout", type=float, default=0.5, help="seconds to wait for the pgnn service before the fixed speed (realtime)")
    p.add_argument("--pgnn-lockstep-timeout", type=float, default=5.0, help="the same in lockstep, where a late answer must not change the flight")


def _mode(args, config):
    return config if args.mode is None else msgspec.structs.replace(config, tracker=args.mode)


def _core(args, node, config, clock):
    from evplanner.nodes.planner import PlannerCore

    timeout_s = args.pgnn_timeout if clock == Clock.REALTIME else max(args.pgnn_timeout, args.pgnn_lockstep_timeout)

    def ask(depth_m, model):
        return node.query("pgnn/speed", SpeedRequest(depth_m=depth_m, model=model), timeout_s)

    return PlannerCore(config, speed_source=ask)


SPEC = role_spec("planner", __doc__, _options, override=_mode, make=_core)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
