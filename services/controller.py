"""controller: Lee geometric tracking. In: state, trajectory, resets, planner acks. Out: rotor commands."""

from evplanner.bus.service import ServiceSpec, main_for
from evplanner.nodes.serve import CONTROLLER_INPUTS, CONTROLLER_LATEST, CONTROLLER_OUTPUTS, serve_controller

SPEC = ServiceSpec(
    "controller", lambda node, args: serve_controller(node),
    inputs=CONTROLLER_INPUTS, latest=CONTROLLER_LATEST, outputs=CONTROLLER_OUTPUTS, doc=__doc__,
)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
