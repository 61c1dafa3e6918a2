"""sim: the PyBullet world. In: rotor commands, resets, acks. Out: state, camera frames, outcome."""

from evplanner.bus.service import ServiceSpec, main_for
from evplanner.nodes.serve import SIM_INPUTS, SIM_OUTPUTS, serve_sim

SPEC = ServiceSpec("sim", lambda node, args: serve_sim(node), inputs=SIM_INPUTS, outputs=SIM_OUTPUTS, doc=__doc__)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
