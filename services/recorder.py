"""recorder: every stream of the run to recordings/<run-id>.mcap (MCAP, zstd, JSON Schemas)."""

from evplanner.bus.service import ServiceSpec, main_for
from evplanner.nodes.observers import serve_recorder


def _options(p):
    p.add_argument("--output", default=None, help="MCAP file (default recordings/<run>.mcap)")
    p.add_argument("--flush-interval", type=float, default=0.5, help="seconds between chunk flushes")


SPEC = ServiceSpec(
    "recorder",
    lambda node, a: serve_recorder(node, a.output or f"recordings/{node.run_id}.mcap", a.flush_interval),
    raw=["**"], add_options=_options, doc=__doc__,
)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
