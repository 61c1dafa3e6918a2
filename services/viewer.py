"""viewer: mirror the run into Rerun, live (--grpc URL) and/or to a file (--save run.rrd)."""

from evplanner.bus.service import ServiceSpec, main_for
from evplanner.nodes.observers import serve_viewer


def _options(p):
    p.add_argument("--save", default=None, help="write a .rrd file")
    p.add_argument("--grpc", default=None, help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")


SPEC = ServiceSpec(
    "viewer", lambda node, a: serve_viewer(node, a.save, a.grpc),
    latest=["sim/state", "sim/frame"], inputs=["plan/trajectory", "sim/outcome", "sensor/events", "track/ev", "track/depth"], add_options=_options, doc=__doc__,
)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
