"""recorder: every stream of the run to recordings/<run-id>.mcap (MCAP, zstd, JSON Schemas).

`--split flight` starts a new file at each flight's reset, `--max-size MB` when the file passes
that size (like `ros2 bag record --max-bag-size`); split files are `<stem>_<n>.mcap`, n = 0, 1, ...
Each file is written as `<name>.part` and renamed when finished; a killed recorder's `.part` is
salvaged with `evplanner recover X.mcap.part -o X.mcap`. The recorder says on `rec/status` (and in
its log) which file it records to.
"""

from evplanner.bus.service import main_for
from evplanner.nodes.serve import table_spec
from evplanner.nodes.observers import SPLITS, serve_recorder


def _options(p):
    p.add_argument("--output", default=None, help="MCAP file (default recordings/<run>.mcap)")
    p.add_argument("--flush-interval", type=float, default=0.5, help="seconds between chunk flushes")
    p.add_argument("--split", choices=SPLITS, default="none", help="flight: a new file at each ctl/reset (<stem>_<n>.mcap)")
    p.add_argument("--max-size", type=float, default=None, metavar="MB", help="a new file when the current one passes MB (10^6 bytes)")


SPEC = table_spec(
    "recorder", lambda node, a: serve_recorder(node, a.output or f"recordings/{node.run_id}.mcap", a.flush_interval, a.split, a.max_size), __doc__, _options,
)

if __name__ == "__main__":
    raise SystemExit(main_for(SPEC))
