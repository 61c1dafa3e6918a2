"""The dataflow graph: each node's streams, its core, and what it waits for in lockstep.

One table serves the Zenoh services (`serve_core`) and the in-process flight (`fly`), so both
run the same cores on the same messages in the same order. Per tick, a node handles its inputs
in the order of its `data` list (within a stream, in publication order).

Lockstep waits, per tick k: a node with a `trigger` opens tick k when that stream's tick-k
message arrives (a node without one, when an upstream ack for k does); it handles tick k once
every upstream node it depends on at k has acked k and everything that ack names has arrived.
Perception nodes act and ack on camera ticks only. The planner waits for *both* trackers on
every camera tick, not only for the one it flies on: the other's detections then belong to the
same ticks in every run (a recording holds all of them, and replaying it through the trackers
gives them back exactly), at no cost to the flight, which only reads its own tracker's.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import partial

from evplanner.config import FlightConfig
from evplanner.errors import BadMessage, ConfigError
from evplanner.streams import EXTERNAL_INPUTS, STREAM
from evplanner.trackers import SENSOR_ROWS, TRACKER, TRACKER_ROWS, Sensor, Tracker, load

Deps = dict[str, Callable[[int], bool]]
Rule = Callable[[int, FlightConfig, object], bool]
"""(tick k, the reset's config, this node's core) -> whether the node waits for that upstream at k."""


def every_tick(k: int, config: FlightConfig, core) -> bool:
    return True


def camera_tick(k: int, config: FlightConfig, core) -> bool:
    """Sensors act (and ack) on the camera's ticks."""
    return config.is_frame_tick(k)


def while_rendering(k: int, config: FlightConfig, core) -> bool:
    """The trackers act when the sim renders, which stops at the planner's commit (`renders_at`)."""
    return core.perceives_at(k, config)


@dataclass(frozen=True)
class NodeRole:
    """A node of the lockstep graph: its core, its inputs in handling order, what opens a tick."""

    name: str
    make: Callable[[FlightConfig, str], object]
    """(config, clock) -> a core with `handle(msg) -> [(stream, msg), ...]` (it matches on the message's type)."""
    data: tuple[str, ...]
    outputs: tuple[str, ...]
    trigger: str | None
    depends_on: tuple[tuple[str, Rule], ...] = ()
    """Upstream node -> the named rule for the ticks it must ack first (by the reset's config,
    not a node-local override: the sim renders by it)."""
    acks: bool = True
    """False: its output (the controller's command) is its ack."""
    latest: tuple[str, ...] = ()
    """Inputs of which a realtime consumer only needs the newest sample."""

    def depends(self, config: FlightConfig, loop: tuple[str, ...], core) -> Deps:
        return {up: partial(rule, config=config, core=core) for up, rule in self.depends_on if up in loop}

    def tick_order(self, stream: str, header) -> tuple:
        """Where a message stands among this node's inputs in lockstep: by tick, then input order,
        then publisher and seq. The services, the in-process flight and `retrack` all use it."""
        return (header.tick, self.data.index(stream), header.source, header.seq)

    @property
    def inputs(self) -> list[str]:
        return ["ctl/reset", "ctl/ack", *[s for s in self.data if s not in self.latest]]

    @property
    def all_outputs(self) -> list[str]:
        return [*self.outputs, "ctl/ack"]


def _core(path: str, with_clock: bool = False, row: Sensor | Tracker | None = None):
    """A core factory from `module:Class`, imported on first use (torch only where the EV tracker
    runs); a sensor's or tracker's core is given its row."""

    def make(config: FlightConfig, clock: str):
        core = load(path)
        args = (config, clock) if with_clock else (config,)
        return core(*args) if row is None else core(*args, row)

    return make


SERVICE_PACKAGE = "evplanner.services"
"""The package of the service modules, one per process."""


@dataclass(frozen=True)
class Service:
    """One process of the pipeline: the table below is the one place its wiring lives. The
    pipeline, `evplanner.services`, the recorder and viewer and `compose.yaml` (`evplanner compose`) all
    derive from it."""

    name: str
    """The node's name: its liveliness token, its status key, its compose process."""
    module: str
    """Its module in `evplanner.services` (`main_module`), the key of its spec in `evplanner.runtime.services`."""
    args: tuple[str, ...] = ()
    role: NodeRole | None = None
    inputs: tuple[str, ...] = ()
    latest: tuple[str, ...] = ()
    outputs: tuple[str, ...] = ()
    raw: tuple[str, ...] = ()
    deploy_args: tuple[str, ...] = ()
    """Extra options in compose.yaml (where the long-running recorder writes, how it splits)."""
    deployed: bool = True
    """In compose.yaml (the viewer is started by hand, pointed at a viewer or a file)."""
    probe: bool = True
    """compose.yaml's readiness probe: `evplanner alive <name>` (its liveliness token)."""
    spec: str | None = None
    """`module:function` returning its `ServiceSpec` (None: the one in `evplanner.runtime.services`)."""
    stop_timeout_s: float = 2.0
    nice: int = 0
    """Scheduling niceness of its process, which the service takes itself at start (with its
    session's autogroup: `bus.sched.apply_niceness`). The sim is the world, which never waits:
    in realtime its ticks come first (-10; below 0 needs CAP_SYS_NICE, and without it the sim
    runs at 0 and says so). The recorder is not on any flight's path and its receive callbacks
    only queue bytes, so on a small machine it yields the CPU to the services that are (5).
    (Not the viewer: its Rerun calls hold the GIL long enough that a niced viewer reads samples
    late, and the router's queue to it then stalls BLOCK publishers.)"""

    @property
    def main_module(self) -> str:
        """What `python -m` runs for it (compose.yaml, `fly --procs`)."""
        return f"{SERVICE_PACKAGE}.{self.module}"

    @property
    def streams(self) -> dict[str, tuple[str, ...]]:
        """inputs (reliable, queued), latest (newest only), outputs, raw: what its node declares."""
        if self.role is not None:
            r = self.role
            return {"inputs": tuple(r.inputs), "latest": r.latest, "outputs": tuple(r.all_outputs), "raw": ()}
        return {"inputs": self.inputs, "latest": self.latest, "outputs": self.outputs, "raw": self.raw}


def _sensor(row: Sensor) -> Service:
    return Service(row.node, "sensor", ("--kind", row.kind), role=NodeRole(row.node, _core(row.core, row=row), ("sim/frame",), (row.output,), "sim/frame"))


def _tracker(row: Tracker) -> Service:
    role = NodeRole(row.node, _core(row.core, with_clock=True, row=row), row.inputs, (row.output,), None, tuple((s, camera_tick) for s in row.sensors))
    return Service(row.node, "tracker", ("--kind", row.mode), role=role)


_DETECTIONS = tuple(t.output for t in TRACKER_ROWS)
TABLE: tuple[Service, ...] = (
    Service("router", "router"),
    Service("sim", "sim", nice=-10, inputs=("ctl/reset", "control/rotors", "ctl/ack", "plan/trajectory", "sim/outcome"),
            outputs=("sim/state", "sim/frame", "sim/outcome", "ctl/ack")),
    *(_sensor(s) for s in SENSOR_ROWS),
    *(_tracker(t) for t in TRACKER_ROWS),
    Service("pgnn", "pgnn"),
    Service("planner", "planner", role=NodeRole(
        "planner", _core("evplanner.dataflow.planner:PlannerCore", with_clock=True), (*_DETECTIONS, "sim/state"), ("plan/trajectory",), "sim/state",
        tuple((t.node, while_rendering) for t in TRACKER_ROWS), latest=("sim/state",))),
    Service("controller", "controller", role=NodeRole(
        "controller", _core("evplanner.dataflow.controller:ControllerCore"), ("plan/trajectory", "sim/state"), ("control/rotors",), "sim/state",
        (("planner", every_tick),), acks=False, latest=("sim/state",))),
    Service("recorder", "recorder", raw=("**",), outputs=("rec/status",),
            deploy_args=("--output", '"${EVP_RECORDINGS:-recordings}/${EVP_RUN:-demo}.mcap"', "--split", "flight"), probe=False, stop_timeout_s=3.0, nice=5),
    Service("monitor", "monitor", inputs=("ctl/reset", *_DETECTIONS, "sim/outcome"), spec="evplanner.io.monitor:spec"),
    Service("viewer", "viewer", latest=("sim/state", "sim/frame", *(s.output for s in SENSOR_ROWS)),
            inputs=("ctl/reset", "plan/trajectory", "sim/outcome", *_DETECTIONS), deployed=False),
)
LOOP_HEAD = "sim"
"""Lockstep's declared loop: the sim steps once every node downstream of it has answered its tick,
so what goes back into the sim (the controller's command) is the one edge allowed to close a cycle."""
_CONTROL_STREAMS = ("ctl/ack", "ctl/reset")
"""Every node's acks and the client's resets: the barrier itself, not edges of the dataflow."""


def check_graph(table: tuple[Service, ...], streams: dict = STREAM, external: tuple[str, ...] = EXTERNAL_INPUTS) -> tuple[str, ...]:
    """Check a table before anything runs (as Drake's `DiagramBuilder.Build()` does) and return
    its nodes in an order every dataflow edge respects. Refused, naming the node or stream: a
    stream with no row or no payload limit, an input that no node puts and that is not declared
    external, a `depends_on` naming no node, a cycle that does not pass through the loop's head."""
    names = {s.name for s in table}
    produced = {o for s in table for o in s.streams["outputs"]}
    for svc in table:
        st = svc.streams
        for stream in (*st["inputs"], *st["latest"], *st["outputs"]):
            row = streams.get(stream)
            if row is None or not (isinstance(row.max_payload_bytes, int) and row.max_payload_bytes > 0):
                raise ConfigError(f"dataflow table: {svc.name}'s stream {stream!r} has no row with a payload limit (evplanner/streams.py)")
        for stream in (*st["inputs"], *st["latest"]):
            if stream not in produced and stream not in external:
                raise ConfigError(f"dataflow table: {svc.name} reads {stream!r}, which no node puts and which is not declared external")
        for up, _ in (svc.role.depends_on if svc.role else ()):
            if up not in names:
                raise ConfigError(f"dataflow table: {svc.name} depends on {up!r}, which is no node of the table")
    return _topological(table)


def _topological(table: tuple[Service, ...]) -> tuple[str, ...]:
    """Kahn's order of the data edges (producer -> reader), leaving out the edges into the loop's head."""
    puts = {s.name: set(s.streams["outputs"]) - set(_CONTROL_STREAMS) for s in table}
    reads = {s.name: set(s.streams["inputs"]) | set(s.streams["latest"]) for s in table}
    edges = {u: {v for v in puts if v != LOOP_HEAD and v != u and puts[u] & reads[v]} for u in puts}
    indegree = {v: sum(v in e for e in edges.values()) for v in puts}
    order, ready = [], [v for v in puts if indegree[v] == 0]
    while ready:
        u = ready.pop(0)
        order.append(u)
        for v in sorted(edges[u], key=list(puts).index):
            indegree[v] -= 1
            if indegree[v] == 0:
                ready.append(v)
    if len(order) < len(puts):
        stuck = [v for v in puts if v not in order]
        raise ConfigError(f"dataflow table: a cycle outside lockstep's declared loop (through {LOOP_HEAD}) among {', '.join(stuck)}")
    return tuple(order)


TOPOLOGICAL_ORDER = check_graph(TABLE)

SERVICES: dict[str, Service] = {s.name: s for s in TABLE}
ROLES: dict[str, NodeRole] = {s.name: s.role for s in TABLE if s.role is not None}

TRACKER_NODES = {t.mode: t.node for t in TRACKER_ROWS}
"""Each perceiving tracker mode (its row's) and the node that serves it."""
PERCEPTION_SERVICES = (*(s.node for s in SENSOR_ROWS), *TRACKER_NODES.values())
CONTROL_SERVICES = ("planner", "controller")
DATAFLOW_ORDER = tuple(n for n in TOPOLOGICAL_ORDER if n in ROLES)
"""The in-process flight calls the nodes in it every tick (checked: `check_graph`)."""
LOOP_SERVICES = ("sim", *CONTROL_SERVICES)
"""The services every flight needs; the perception chain joins when the camera renders."""


def flight_needs(config: FlightConfig) -> tuple[str, ...]:
    """The services a flight cannot do without: the sim and the control nodes, and for a
    perceiving mode that mode's tracker and the sensors it reads."""
    row = TRACKER.get(config.tracker)
    chain = (*row.sensors, row.node) if config.perceiving else ()
    return ("sim", *chain, *CONTROL_SERVICES)


def services_for(config: FlightConfig) -> tuple[str, ...]:
    """The nodes a flight needs: the perception chain whenever the camera renders."""
    return DATAFLOW_ORDER if config.frame_rate_hz > 0 else CONTROL_SERVICES


def handle(core, msg, on_bad: Callable[[BadMessage], None]) -> list[tuple[str, object]]:
    """`core.handle`, with unusable content reported to `on_bad` and dropped (nothing published)."""
    try:
        return core.handle(msg)
    except BadMessage as e:
        on_bad(e)
        return []
