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

from evplanner.config import FlightConfig
from evplanner.errors import BadMessage

Deps = dict[str, Callable[[int], bool]]


def _every_tick(_k: int) -> bool:
    return True


@dataclass(frozen=True)
class NodeRole:
    name: str
    make: Callable[[FlightConfig, str], object]
    """(config, clock) -> a core with `handle(msg) -> [(stream, msg), ...]` (it matches on the message's type)."""
    data: tuple[str, ...]
    outputs: tuple[str, ...]
    trigger: str | None
    depends: Callable[[FlightConfig, tuple[str, ...], object], Deps]
    """(the reset's config, loop services, this node's core) -> upstream node -> the ticks it must
    ack first. The reset's config, not a node-local override: the sim renders by it."""
    acks: bool = True
    """False: its output (the controller's command) is its ack."""
    latest: tuple[str, ...] = ()
    """Inputs of which a realtime consumer only needs the newest sample."""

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


def _planner(config: FlightConfig, clock: str):
    from evplanner.nodes.planner import PlannerCore

    return PlannerCore(config)


def _controller(config: FlightConfig, clock: str):
    from evplanner.nodes.controller import ControllerCore

    return ControllerCore(config)


def _perception(kind: str):
    def make(config: FlightConfig, clock: str):
        from evplanner.nodes import perception

        cls = {"event_sensor": perception.EventSensorCore, "depth_sensor": perception.DepthSensorCore}.get(kind)
        if cls is not None:
            return cls(config)
        return {"tracker_ev": perception.EvTrackerCore, "tracker_depth": perception.DepthTrackerCore}[kind](config, clock)

    return make


def _only(deps: Deps, loop: tuple[str, ...]) -> Deps:
    return {k: v for k, v in deps.items() if k in loop}


ROLES: dict[str, NodeRole] = {
    r.name: r
    for r in (
        NodeRole("event_sensor", _perception("event_sensor"), ("sim/frame",), ("sensor/events",), "sim/frame", lambda c, loop, core: {}),
        NodeRole("depth_sensor", _perception("depth_sensor"), ("sim/frame",), ("sensor/depth",), "sim/frame", lambda c, loop, core: {}),
        NodeRole(
            "tracker_ev", _perception("tracker_ev"), ("sensor/depth", "sensor/events"), ("track/ev",), None,
            lambda c, loop, core: _only({"event_sensor": c.is_frame_tick, "depth_sensor": c.is_frame_tick}, loop),
        ),
        NodeRole(
            "tracker_depth", _perception("tracker_depth"), ("sensor/depth",), ("track/depth",), None,
            lambda c, loop, core: _only({"depth_sensor": c.is_frame_tick}, loop),
        ),
        NodeRole(
            "planner", _planner, ("track/ev", "track/depth", "sim/state"), ("plan/trajectory",), "sim/state",
            lambda c, loop, core: _only({"tracker_ev": lambda k: core.perceives_at(k, c), "tracker_depth": lambda k: core.perceives_at(k, c)}, loop),
            latest=("sim/state",),
        ),
        NodeRole(
            "controller", _controller, ("plan/trajectory", "sim/state"), ("control/rotors",), "sim/state",
            lambda c, loop, core: _only({"planner": _every_tick}, loop), acks=False, latest=("sim/state",),
        ),
    )
}

PERCEPTION_SERVICES = ("event_sensor", "depth_sensor", "tracker_ev", "tracker_depth")
CONTROL_SERVICES = ("planner", "controller")
DATAFLOW_ORDER = (*PERCEPTION_SERVICES, *CONTROL_SERVICES)
"""A topological order: the in-process flight calls the nodes in it every tick."""


TRACKER_NODES = {"ev": "tracker_ev", "depth": "tracker_depth"}
"""Each perceiving tracker mode and the node that serves it."""


def flight_needs(config: FlightConfig) -> tuple[str, ...]:
    """The services a flight cannot do without: the sim and the control nodes, and for a
    perceiving mode the sensors and that mode's tracker."""
    chain = ("event_sensor", "depth_sensor", TRACKER_NODES[config.tracker]) if config.perceiving else ()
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
