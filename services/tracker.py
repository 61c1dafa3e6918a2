"""tracker: the gate tracker, `--kind ev` (spiking network on events, depth fusion) or `--kind depth` (depth image). In: events and/or depth frames, resets, acks. Out: detections, acks."""

from evplanner.bus.service import main_for
from evplanner.nodes.graph import TRACKER_NODES
from evplanner.nodes.serve import role_spec

KINDS = tuple(TRACKER_NODES)


def _options(p):
    p.add_argument("--kind", choices=KINDS, required=True, help="ev: spiking tracker on events; depth: depth-image tracker")


def _resolve(args):
    return role_spec(TRACKER_NODES[args.kind], __doc__, _options)


SPEC = role_spec("tracker_ev", __doc__, _options, resolve=_resolve)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
