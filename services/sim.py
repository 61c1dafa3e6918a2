"""sim: the PyBullet world. In: rotor commands, resets, acks. Out: state, camera frames, outcome."""

from evplanner.config import Clock
from evplanner.bus.service import ServiceSpec, main_for
from evplanner.nodes.serve import SIM_INPUTS, SIM_OUTPUTS, serve_sim

def _options(p):
    p.add_argument("--clock", choices=[c.value for c in Clock], default=None, help="override the clock each reset asks for")


SPEC = ServiceSpec(
    "sim", lambda node, args: serve_sim(node, args.clock), inputs=SIM_INPUTS, outputs=SIM_OUTPUTS, add_options=_options, doc=__doc__,
)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
