"""One flight and the demo (its two trackers on one scenario), their exit codes; the energy model."""

from __future__ import annotations

import click

from evplanner.cli.options import EXIT_CODES_HELP, emit_json, exit_codes_help, needs, run_option, scenario_options
from evplanner.config import MAX_SPEED_M_S, TRACKERS, Clock, FlightConfig
from evplanner.energy.params import DEFAULT_ENERGY, ENERGY_SETS
from evplanner.errors import FellBehind, FlightAborted
from evplanner.planner.estimate import CommitRule
from evplanner.planner.params import PlannerParams
from evplanner.scenario import MAX_GATE_SPEED_M_S, Scenario
from evplanner.trackers import TRACKER_ROWS
from evplanner.tracking.params import LatencyMode, PerceptionSpan

GATE_SPEED_M_S = Scenario().gate_speed_m_s
CRUISE_SPEED_M_S = PlannerParams().cruise_speed_m_s
"""The defaults of `fly` and `demo`, from their owners (the scenario, the planner)."""
TRACKER_HELP = "Gate perception: oracle (ground truth), " + ", ".join(f"{t.mode} ({t.about})" for t in TRACKER_ROWS) + "."


@click.command(epilog=EXIT_CODES_HELP)
@scenario_options
@click.option("--gate-speed", "gate_speed_m_s", type=float, default=GATE_SPEED_M_S, show_default=True, help=f"Gate speed v_r (m/s, 0..{MAX_GATE_SPEED_M_S:g}).")
@click.option("--gate-maneuver", "gate_maneuver", metavar="T:V", default=None,
              help=f"The gate changes course: T s after the start its velocity becomes V m/s (signed, |V| <= {MAX_GATE_SPEED_M_S:g}); it still bounces at +-L.")
@click.option("--tracker", type=click.Choice(TRACKERS), default="oracle", show_default=True, help=TRACKER_HELP)
@click.option("--cruise-speed", "cruise_speed_m_s", type=float, default=CRUISE_SPEED_M_S, show_default=True,
              help=f"Speed of the `fixed` velocity model and the fallback (m/s, up to {MAX_SPEED_M_S:g}).")
@click.option("--energy-set", type=click.Choice(sorted(ENERGY_SETS)), default=DEFAULT_ENERGY.name, show_default=True, help="Motor energy parameter set.")
@click.option("--clock", type=click.Choice([c.value for c in Clock]), default=Clock.LOCKSTEP.value, show_default=True, help="lockstep: deterministic; realtime: paced to the wall clock.")
@click.option("--camera-rate", "camera_rate_hz", type=int, default=0, show_default=True, help="Render the on-board camera at this rate (Hz, 0: off; the viewer defaults it to 30).")
@click.option("--max-sim-time", "max_sim_time_s", type=float, default=FlightConfig().max_sim_time_s, show_default=True,
              help="Sim seconds before the flight is given up as timed out.")
@click.option("--latency", type=click.Choice([m.value for m in sorted(LatencyMode, key=lambda m: m is not LatencyMode.CALIBRATED)]), default=LatencyMode.CALIBRATED.value, show_default=True,
              help="Lockstep: charge each detection a latency drawn from the live calibration with the run's seed (reproducible), "
                   "the constant latency model, or the measured compute plus the model's hops (not bit-reproducible).")
@click.option("--commit-rule", type=click.Choice([r.value for r in reversed(CommitRule)]), default=CommitRule.UNCERTAINTY.value, show_default=True,
              help="When the planner commits: uncertainty (the predicted crossing known to within the ring's clearance) or span (0.25 s of tight fit).")
@click.option("--perception", "perception_span", type=click.Choice([p.value for p in PerceptionSpan]), default=PerceptionSpan.HOVER_ONLY.value, show_default=True,
              help="hover-only: perceive while hovering, commit, fly open loop (the paper's); whole-flight: the camera and trackers run to the end and the planner replans in flight.")
@click.option("--camera-after-commit", is_flag=True, help="Keep the camera and trackers running after the planner commits (default: they stop; the flight is the same).")
@click.option("--renderer", type=click.Choice(["raycast", "pybullet"]), default="raycast", show_default=True,
              help="Camera renderer: raycast (analytic, fast) or pybullet (TinyRenderer, the reference).")
@click.option("--in-process", "in_process", is_flag=True, help="Skip Zenoh: call the node cores directly (the reference loop; fastest).")
@run_option(help_text="Run id (default: time stamp + random suffix).")
@click.option("--connect", default=None, help="Fly on already running services (e.g. `evplanner up`) through this router.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None, help="Write a PNG of the flight here (with --in-process).")
@click.option("--strict", is_flag=True, help="Realtime: exit 4 if the flight fell behind (a tick later than a camera period, or any drop).")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a summary.")
@click.pass_context
def fly(ctx, depth_m, drone_y_m, gate_y_m, gate_direction, seed, record, record_frames, rrd, force, procs, velocity_model, gate_speed_m_s, gate_maneuver, tracker, cruise_speed_m_s,
        energy_set, clock, camera_rate_hz, max_sim_time_s, latency, commit_rule, perception_span, camera_after_commit, renderer, in_process, run_id, connect, plot_path, strict, as_json):
    """Hover, perceive the gate, plan and fly through it over the Zenoh services; print the outcome.

    A flight that is aborted (a service or the router went away, a service refused it) ends
    within seconds with the reason; a realtime flight that fell behind says so. Ctrl-C ends it
    with exit 130 (with --json, an object saying it was interrupted)."""
    from evplanner.bus.config import connect_endpoints
    from evplanner.experiments.flights import FlyOptions, flight_config, fly_lines, resolve_outputs, run_flight
    from evplanner.world.gate import GateManeuver

    _flight_partners(ctx, record)
    needs(ctx, "strict", clock == Clock.REALTIME.value, "--clock realtime (a lockstep flight never falls behind)")
    needs(ctx, "latency", clock == Clock.LOCKSTEP.value, "--clock lockstep (a realtime flight's latency is always measured)")
    if connect is not None:
        connect_endpoints(connect)
    if rrd is not None and camera_rate_hz == 0 and tracker == "oracle":
        camera_rate_hz = 30
    config = flight_config(depth_m, drone_y_m, gate_y_m, gate_speed_m_s, int(gate_direction), tracker, cruise_speed_m_s, energy_set, seed, camera_rate_hz, velocity_model, max_sim_time_s,
                           latency, renderer, camera_after_commit, commit_rule, None if gate_maneuver is None else GateManeuver.parse(gate_maneuver),
                           PerceptionSpan(perception_span))
    opts = resolve_outputs(FlyOptions(clock=clock, record=record, record_frames=record_frames, rrd=rrd, procs=procs, in_process=in_process, run_id=run_id,
                                      plot_path=plot_path, connect=connect, force=force))  # the overwrite rule, before anything starts
    try:
        report = run_flight(config, opts, progress=not as_json)
    except KeyboardInterrupt:
        if as_json:
            emit_json({"interrupted": True, "success": False, "run_id": None if in_process else opts.run_id, "tracker": tracker, "seed": seed, "clock": clock,
                        "recording": opts.record, "rrd": opts.rrd, "plot": opts.plot_path})
        raise
    if as_json:
        emit_json(report)
    elif not report["aborted"]:
        click.echo("\n".join(fly_lines(report)))
    _verdict(report, strict)


def _flight_partners(ctx: click.Context, record) -> None:
    """The options of `fly` and `demo` that do nothing without a partner."""
    needs(ctx, "record_frames", record is not None, "--record (it keeps every camera image of the recording)")


def _verdict(report: dict, strict: bool = False) -> None:
    """Exit code and stderr line of a flight (see EXIT_CODES): aborted 3, behind 4 with `strict`
    (it takes precedence over failed: a flight that fell behind was not flown in real time), failed 1; behind is
    warned either way."""
    if report["aborted"]:
        raise FlightAborted(f"flight aborted: {report['reason']}", report["service"])
    if report.get("behind"):
        from evplanner.experiments.flights import behind_text

        click.echo(f"evplanner: warning: the pipeline fell behind real time ({behind_text(report)})", err=True)
    if report.get("reason"):
        click.echo(f"evplanner: warning: {report['reason']}", err=True)
    if report.get("failsafe"):
        v = report["touchdown_speed_m_s"]
        click.echo(f"evplanner: failsafe {report['failsafe']}: " + ("no touchdown" if v is None else f"touched down at {v:.2f} m/s")
                   + (" (a collision)" if report["collided"] else ""), err=True)
    if not report["success"]:
        why = (f"failsafe {report['failsafe']}" if report.get("failsafe") else
               "timed out" if report["timed_out"] else ("collided" if report["collided"] else "missed the gate"))
        click.echo(f"evplanner: the {report['tracker']} flight failed: {why}", err=True)
    if strict and report.get("behind"):
        raise click.exceptions.Exit(FellBehind.exit_code)
    if not report["success"]:
        raise click.exceptions.Exit(1)


@click.command(epilog=exit_codes_help(0, 1, 2, 3))  # lockstep: never behind
@scenario_options
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object with both flights.")
@click.pass_context
def demo(ctx, depth_m, drone_y_m, gate_y_m, gate_direction, seed, record, record_frames, rrd, force, procs, velocity_model, as_json):
    """EV-Planner (event camera + SNN) and Depth-Planner on the same scenario, over the Zenoh services."""
    from evplanner.experiments.flights import FlyOptions, demo_lines, flight_config, resolve_outputs, run_demo

    _flight_partners(ctx, record)
    config = flight_config(depth_m, drone_y_m, gate_y_m, GATE_SPEED_M_S, int(gate_direction), "ev", CRUISE_SPEED_M_S, DEFAULT_ENERGY.name, seed,
                           velocity_model=velocity_model)
    report = run_demo(config, resolve_outputs(FlyOptions(record=record, record_frames=record_frames, rrd=rrd, procs=procs, force=force)))
    if as_json:
        emit_json(report)
    else:
        click.echo("\n".join(demo_lines(report, seed)))
    for r in report["flights"].values():
        _verdict(r)


@click.group()
def energy() -> None:
    """The brushless-DC motor energy model."""


@energy.command("hover")
@click.option("--set", "set_name", type=click.Choice(sorted(ENERGY_SETS)), default=DEFAULT_ENERGY.name, show_default=True, help="Parameter set.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def energy_hover(set_name, as_json):
    """Power drawn by the four motors while the Bebop 2 hovers."""
    from evplanner.energy import hover_power_w
    from evplanner.energy.params import energy_set

    params = energy_set(set_name)
    p = hover_power_w(energy=params)
    if as_json:
        emit_json({"power_w": p, "set": params.name})
    else:
        click.echo(f"hover power ({params.name}): {p:.2f} W")


COMMANDS = (fly, demo, energy)
