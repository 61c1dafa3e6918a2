"""controller: Lee geometric tracking. In: state, trajectory, resets, planner acks. Out: rotor commands."""

from evplanner.bus.service import main_for
from evplanner.nodes.serve import role_spec

SPEC = role_spec("controller", __doc__)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
