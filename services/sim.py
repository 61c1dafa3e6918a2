"""sim: the PyBullet world. In: rotor commands, resets, acks. Out: state, camera frames, outcome."""

from evplanner.config import Clock
from evplanner.bus.service import main_for
from evplanner.nodes.serve import serve_sim, table_spec

def _options(p):
    p.add_argument("--clock", choices=[c.value for c in Clock], default=None, help="override the clock each reset asks for")


SPEC = table_spec("sim", lambda node, args: serve_sim(node, args.clock), __doc__, _options)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
