"""Every service's `ServiceSpec`: its options and serve loop over a library core, its streams from
the dataflow table. `evplanner/services/<module>.py` only runs one (`python -m evplanner.services.sim ...`);
a pipeline of threads (`evplanner fly`) takes the same specs from here, so the library never
imports `evplanner.services`."""

from __future__ import annotations

import importlib

import msgspec

from evplanner.bus.sched import realtime_wake_latency_us
from evplanner.bus.service import ServiceSpec, main_for
from evplanner.config import TRACKERS, Clock
from evplanner.dataflow.graph import TABLE
from evplanner.dataflow.serve import role_spec, serve_sim, table_spec, warm_up
from evplanner.dataflow.sim import SimCore
from evplanner.messages import SpeedReply, SpeedRequest
from evplanner.trackers import SENSOR, SENSOR_ROWS, TRACKER, TRACKER_ROWS


def _sim() -> ServiceSpec:
    def options(p):
        p.add_argument("--clock", choices=[c.value for c in Clock], default=None, help="override the clock each reset asks for")

    return table_spec("sim", lambda node, args: serve_sim(node, args.clock),
                      "sim: the PyBullet world. In: rotor commands, resets, acks, the client's abort. Out: state, camera frames, outcome.", options,
                      prepare=_prepare_sim)


def _prepare_sim() -> None:
    realtime_wake_latency_us()  # a bad EVP_WAKE_LATENCY_US stops the sim at start, with one line, not at its first realtime flight
    warm_up(lambda config, _clock: SimCore(config))


def _by_kind(what: str, rows: dict, first_node: str) -> ServiceSpec:
    """One service module for every row of a kind (`--kind`): its node, streams and core are the row's."""
    kinds = "; ".join(f"`--kind {k}`: {r.about}" for k, r in rows.items())
    doc = f"{what}: {kinds}. In: its inputs, resets, acks. Out: its output, acks."

    def options(p):
        p.add_argument("--kind", choices=tuple(rows), required=True, help=kinds)

    return role_spec(first_node, doc, options, resolve=lambda args: role_spec(rows[args.kind].node, doc, options))


def _tracker() -> ServiceSpec:
    return _by_kind("tracker", TRACKER, TRACKER_ROWS[0].node)


def _sensor() -> ServiceSpec:
    return _by_kind("sensor", SENSOR, SENSOR_ROWS[0].node)


def _planner() -> ServiceSpec:
    def options(p):
        p.add_argument("--mode", choices=TRACKERS, default=None, help="fly on this tracker whatever each reset asks for (default: the reset's)")
        p.add_argument("--pgnn-timeout", type=float, default=0.5, help="seconds to wait for the pgnn service before the fixed speed (realtime)")
        p.add_argument("--pgnn-lockstep-timeout", type=float, default=5.0, help="the same in lockstep, where a late answer must not change the flight")

    def mode(args, config):
        return config if args.mode is None else msgspec.structs.replace(config, tracker=args.mode)

    def core(args, node, config, clock):
        from evplanner.dataflow.planner import PlannerCore

        timeout_s = args.pgnn_timeout if clock == Clock.REALTIME else max(args.pgnn_timeout, args.pgnn_lockstep_timeout)
        return PlannerCore(config, clock, speed_source=lambda depth_m, model: node.query("pgnn/speed", SpeedRequest(depth_m=depth_m, model=model), timeout_s))

    doc = ("planner: the gate's motion from ground truth (oracle) or from EV/depth detections, Algorithm 1, t_traj from the velocity "
           "model (asks the pgnn service), the feasible minimum-jerk flight. In: state, detections, resets, acks. Out: trajectory, acks.")
    return role_spec("planner", doc, options, override=mode, make=core)


def _pgnn() -> ServiceSpec:
    def load() -> None:
        """The models, loaded before the service says it is up (a flight that finds it alive gets
        answers, not the fixed-speed fallback while they load)."""
        from evplanner.pgnn.speeds import MODELS, model

        for name in MODELS:
            model(name)

    def serve(node, args):
        from evplanner.pgnn.speeds import answer

        def handle(req):
            if req is None:
                return SpeedReply(depth_m=float("nan"), model="", error="request is not a SpeedRequest")
            return answer(req.depth_m, req.model)

        node.serve_queries("pgnn/speed", handle)

    return table_spec("pgnn", serve, "pgnn: the velocity models as a Zenoh queryable. Query evp/<run>/pgnn/speed with a SpeedRequest "
                      "(depth, model); reply: SpeedReply (speed, t_traj = depth / speed, extrapolated, or error).", prepare=load)


def _recorder() -> ServiceSpec:
    from evplanner.io.observers import FRAME_IMAGE_RATE_HZ, SPLITS, serve_recorder

    def options(p):
        p.add_argument("--output", default=None, help="MCAP file (default recordings/<run>.mcap)")
        p.add_argument("--flush-interval", type=float, default=0.5, help="seconds between chunk flushes")
        p.add_argument("--split", choices=SPLITS, default="none", help="flight: a new file at each ctl/reset (<stem>_<n>.mcap)")
        p.add_argument("--max-size", type=float, default=None, metavar="MB", help="a new file when the current one passes MB (10^6 bytes)")
        p.add_argument("--frame-rate", type=float, default=FRAME_IMAGE_RATE_HZ, metavar="HZ",
                       help="keep camera intensity images at this rate (0: none; poses and ground truth are kept for every frame)")
        p.add_argument("--record-frames", action="store_true", help="keep every camera intensity image (replaying the event sensor needs them)")
        p.add_argument("--force", action="store_true", help="write over an existing --output (default: the next free stem.N.mcap)")

    doc = ("recorder: every stream of the run to recordings/<run-id>.mcap (MCAP, zstd, JSON Schemas). `--split flight` starts a new file "
           "at each flight's reset, `--max-size MB` when the file passes that size; split files are <stem>_<n>.mcap. Each file is "
           "written as <name>.part and renamed when finished; it says on rec/status which file it records to.")
    return table_spec("recorder", lambda node, a: serve_recorder(
        node, a.output or f"recordings/{node.run_id}.mcap", a.flush_interval, a.split, a.max_size, None if a.record_frames else a.frame_rate,
        overwrite=a.force),
                      doc, options)


def _viewer() -> ServiceSpec:
    from evplanner.io.observers import LIVE_VIEW_RATE_HZ, serve_viewer

    def options(p):
        p.add_argument("--save", default=None, help="write a .rrd file")
        p.add_argument("--grpc", default=None, help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
        p.add_argument("--rate", type=float, default=LIVE_VIEW_RATE_HZ, metavar="HZ",
                       help="log states, images and event overlays at most this often in sim time (0: all); detections always")

    return table_spec("viewer", lambda node, a: serve_viewer(node, a.save, a.grpc, a.rate),
                      "viewer: mirror the run into Rerun, live (--grpc URL) and/or to a file (--save run.rrd).", options)


def _node(name: str, doc: str):
    return lambda: role_spec(name, doc)


_BUILDERS = {
    "sim": _sim,
    "sensor": _sensor,
    "tracker": _tracker,
    "planner": _planner,
    "controller": _node("controller", "controller: Lee geometric tracking. In: state, trajectory, resets, planner acks. Out: rotor commands."),
    "pgnn": _pgnn,
    "recorder": _recorder,
    "viewer": _viewer,
}


def _builder(module: str):
    """The spec builder of a module: the table entry's `spec`, else the one above."""
    entry = next((s for s in TABLE if s.module == module and s.module != "router"), None)
    if entry is None:
        raise KeyError(module)
    if entry.spec is None:
        return _BUILDERS[module]
    path, _, func = entry.spec.partition(":")
    return getattr(importlib.import_module(path), func)


class _Registry(dict):
    """module name -> ServiceSpec, built on first use (so importing this stays cheap)."""

    def __missing__(self, module: str) -> ServiceSpec:
        spec = self[module] = _builder(module)()
        return spec


SPECS = _Registry()
MODULES = tuple(dict.fromkeys(s.module for s in TABLE if s.module != "router"))


def main(module: str, argv=None) -> int:
    """`python -m evplanner.services.<module>`: run that service until SIGTERM/SIGINT."""
    return main_for(SPECS[module], argv)
