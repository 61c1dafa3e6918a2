"""viewer: mirror the run into Rerun, live (--grpc URL) and/or to a file (--save run.rrd)."""

from evplanner.bus.service import main_for
from evplanner.nodes.serve import table_spec
from evplanner.nodes.observers import serve_viewer


def _options(p):
    p.add_argument("--save", default=None, help="write a .rrd file")
    p.add_argument("--grpc", default=None, help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")


SPEC = table_spec("viewer", lambda node, a: serve_viewer(node, a.save, a.grpc), __doc__, _options)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
