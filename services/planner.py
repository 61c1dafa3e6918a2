"""planner: Algorithm 1 and the feasible minimum-jerk flight. In: state, resets. Out: trajectory, acks."""

from evplanner.bus.service import ServiceSpec, main_for
from evplanner.nodes.serve import PLANNER_INPUTS, PLANNER_LATEST, PLANNER_OUTPUTS, serve_planner

SPEC = ServiceSpec(
    "planner", lambda node, args: serve_planner(node),
    inputs=PLANNER_INPUTS, latest=PLANNER_LATEST, outputs=PLANNER_OUTPUTS, doc=__doc__,
)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
