"""The `evplanner` command line. Every command has --help; scripts use --json."""

from __future__ import annotations

import os
import sys

import click
import msgspec
import numpy as np

from evplanner.config import TRACKERS, Clock
from evplanner.energy.params import ENERGY_SETS
from evplanner.errors import EXIT_CODES, ConfigError, EvplannerError, FellBehind, FlightAborted


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise NotImplementedError(f"cannot encode {type(obj).__name__} as JSON")


_JSON = msgspec.json.Encoder(enc_hook=_json_default)


def _emit_json(obj) -> None:
    click.echo(_JSON.encode(obj).decode())


SECTIONS = {
    "Start here": ("demo", "fly"),
    "Pipelines": ("up", "ps", "alive", "topic", "compose", "certs", "soak"),
    "Recordings": ("record", "info", "view", "replay", "retrack", "compare", "convert", "export", "recover"),
    "Experiments": ("sweep", "report", "table", "eval", "pgnn", "energy"),
    "Benchmarks": ("bench",),
}
"""The top-level help's groups of commands, in order; a command in none of them is listed under Other."""


class _SectionedGroup(click.Group):
    """A group whose help lists its commands by `SECTIONS`, starting with where to start, and
    whose commands end on Ctrl-C with one line and exit 130."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except KeyboardInterrupt:  # caught before click's own handler, which prints a blank line first
            click.echo("evplanner: interrupted", err=True)
            raise click.exceptions.Exit(130) from None

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        names = [n for n in self.list_commands(ctx) if not self.get_command(ctx, n).hidden]
        placed = {n for members in SECTIONS.values() for n in members}
        sections = [*SECTIONS.items(), ("Other", tuple(n for n in names if n not in placed))]
        limit = formatter.width - 6 - max(map(len, names))
        for title, members in sections:
            rows = [(n, self.get_command(ctx, n).get_short_help_str(limit)) for n in members if n in names]
            if rows:
                with formatter.section(title):
                    formatter.write_dl(rows)


@click.group(cls=_SectionedGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="evplanner")
def cli() -> None:
    """Fly a simulated Parrot Bebop 2 through a moving ring gate with near-minimum energy.

    New here? `evplanner demo` flies EV-Planner and Depth-Planner on one scenario; `evplanner fly --help` for one flight."""


class _VelocityModel(click.ParamType):
    """pgnn, ann, interp, fixed or fixed:V, checked by the config's own rule."""

    name = "model"

    def get_metavar(self, param, ctx=None) -> str:
        return "[pgnn|ann|interp|fixed|fixed:V]"

    def convert(self, value, param, ctx):
        from evplanner.config import parse_velocity_model

        try:
            parse_velocity_model(value)
        except EvplannerError as e:
            self.fail(str(e), param, ctx)
        return value


VELOCITY_MODEL = _VelocityModel()
GATE_DIRECTION = click.Choice(["-1", "+1", "1"])
_L_M = 2.0
"""The gate's half travel (GateParams.half_range_m), for the help texts."""


def exit_codes_help(*codes: int) -> str:
    """The epilog of a command that flies: the exit codes it can end with (default: all)."""
    return "\b\nExit codes:\n" + "\n".join(f"  {code}  {what}" for code, what in EXIT_CODES.items() if not codes or code in codes)


EXIT_CODES_HELP = exit_codes_help()


def seed_option(help_text: str = "Seed of every random source of the run (0..2^32-1).", flight: bool = False):
    """`--seed`, one definition for every command, with the config's bound (0..2^32-1). A flight's
    is checked where its config is built (one rule, one message), the others' here."""
    from evplanner.config import MAX_SEED

    return click.option("--seed", type=int if flight else click.IntRange(0, MAX_SEED), default=0, show_default=True, help=help_text)


def workers_option(default: int, what: str = "Worker processes in parallel."):
    return click.option("--workers", type=click.IntRange(1), default=default, show_default=True, help=what)


def force_option(what: str = "the output"):
    """`--force`, the one overwrite rule's way out (evplanner/safepath.py): write over an existing
    `what`; never over the input."""
    return click.option("--force", is_flag=True, help=f"Write over {what} if it exists (never over the input).")


def run_option(default: str | None = None, required: bool = False, help_text: str = "Run id (evp/<run>/**)."):
    """`--run`, one spelling for every command that takes a run, with `--run-id` as its alias."""
    return click.option("--run", "--run-id", "run_id", default=default, required=required, show_default=default is not None, help=help_text)


def _given(ctx: click.Context, name: str) -> bool:
    """True if option `name` was set on the command line (or its environment variable), not defaulted."""
    from click.core import ParameterSource

    return ctx.get_parameter_source(name) in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)


def needs(ctx: click.Context, name: str, partner_given: bool, partner: str, flag: str | None = None) -> None:
    """A usage error (exit 2) for option `name` (spelled `flag`) that would silently do nothing without its partner."""
    if _given(ctx, name) and not partner_given:
        raise click.UsageError(f"{flag or '--' + name.replace('_', '-')} needs {partner}", ctx)


def check_output(output, *inputs, force: bool = False) -> None:
    """The overwrite rule (evplanner/safepath.py), imported only by the commands that write."""
    from evplanner.safepath import check_output as check

    check(output, *inputs, force=force)


def _scenario_options(f):
    """The start configuration, shared by `fly` and `demo` (bounds: evplanner/scenario.py)."""
    from evplanner.scenario import DEPTH_RANGE_M, DRONE_Y_MARGIN_M

    lo, hi = DEPTH_RANGE_M
    for option in reversed((
        click.option("--depth", "depth_m", type=float, default=4.0, show_default=True, help=f"Distance from the drone to the gate plane (m, {lo:g}..{hi:g})."),
        click.option("--drone-y", "drone_y_m", type=float, default=0.0, show_default=True, help=f"Drone start Y (m, within +-{_L_M + DRONE_Y_MARGIN_M:g})."),
        click.option("--gate-y", "gate_y_m", type=float, default=2.0, show_default=True, help=f"Gate start Y (m), within +-L = +-{_L_M:g} m (its travel)."),
        click.option("--gate-direction", type=GATE_DIRECTION, default="-1", show_default=True, help="Gate start direction."),
        seed_option(flight=True),
        click.option("--record", "record", is_flag=False, flag_value="", default=None, metavar="[PATH]", help="Record every stream to MCAP (default recordings/<run-id>.mcap)."),
        click.option("--record-frames", is_flag=True, help="With --record: keep every camera image (default: 10 Hz; replaying the event sensor needs all)."),
        click.option("--rrd", "rrd", is_flag=False, flag_value="", default=None, metavar="[PATH]", help="Mirror the run to a Rerun file (default recordings/<run-id>.rrd)."),
        force_option("an existing output file"),
        click.option("--procs", is_flag=True, help="Run each service as its own OS process (default: threads of this process, still over Zenoh)."),
        click.option("--velocity-model", type=VELOCITY_MODEL, default="pgnn", show_default=True,
                     help="What sets t_traj = depth / v: pgnn (the physics-guided network), ann, interp, fixed (the cruise speed), fixed:V."),
    )):
        f = option(f)
    return f


@cli.command(epilog=EXIT_CODES_HELP)
@_scenario_options
@click.option("--gate-speed", "gate_speed_m_s", type=float, default=0.8, show_default=True, help="Gate speed v_r (m/s, 0..4).")
@click.option("--tracker", type=click.Choice(TRACKERS), default="oracle", show_default=True, help="Gate perception: oracle (ground truth), ev (event camera + SNN), depth (depth camera).")
@click.option("--cruise-speed", "cruise_speed_m_s", type=float, default=3.0, show_default=True, help="Speed of the `fixed` velocity model and the fallback (m/s, up to 16).")
@click.option("--energy-set", type=click.Choice(sorted(ENERGY_SETS)), default="public_code", show_default=True, help="Motor energy parameter set.")
@click.option("--clock", type=click.Choice([c.value for c in Clock]), default=Clock.LOCKSTEP.value, show_default=True, help="lockstep: deterministic; realtime: paced to the wall clock.")
@click.option("--camera-rate", "camera_rate_hz", type=int, default=0, show_default=True, help="Render the on-board camera at this rate (Hz, 0: off; the viewer defaults it to 30).")
@click.option("--max-sim-time", "max_sim_time_s", type=float, default=30.0, show_default=True, help="Sim seconds before the flight is given up as timed out.")
@click.option("--latency", type=click.Choice(["calibrated", "model", "measured"]), default="calibrated", show_default=True,
              help="Lockstep: charge each detection a latency drawn from the live calibration with the run's seed (reproducible), "
                   "the constant latency model, or the measured compute plus the model's hops (not bit-reproducible).")
@click.option("--commit-rule", type=click.Choice(["uncertainty", "span"]), default="uncertainty", show_default=True,
              help="When the planner commits: uncertainty (the predicted crossing known to within the ring's clearance) or span (0.25 s of tight fit).")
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
def fly(ctx, depth_m, drone_y_m, gate_y_m, gate_direction, seed, record, record_frames, rrd, force, procs, velocity_model, gate_speed_m_s, tracker, cruise_speed_m_s,
        energy_set, clock, camera_rate_hz, max_sim_time_s, latency, commit_rule, camera_after_commit, renderer, in_process, run_id, connect, plot_path, strict, as_json):
    """Hover, perceive the gate, plan and fly through it over the Zenoh services; print the outcome.

    A flight that is aborted (a service or the router went away, a service refused it) ends
    within seconds with the reason; a realtime flight that fell behind says so. Ctrl-C ends it
    with exit 130 (with --json, an object saying it was interrupted)."""
    from evplanner.bus.config import connect_endpoints
    from evplanner.experiments.flights import FlyOptions, flight_config, resolve_outputs, run_flight

    _flight_partners(ctx, record)
    needs(ctx, "strict", clock == Clock.REALTIME.value, "--clock realtime (a lockstep flight never falls behind)")
    needs(ctx, "latency", clock == Clock.LOCKSTEP.value, "--clock lockstep (a realtime flight's latency is always measured)")
    if connect is not None:
        connect_endpoints(connect)
    if rrd is not None and camera_rate_hz == 0 and tracker == "oracle":
        camera_rate_hz = 30
    config = flight_config(depth_m, drone_y_m, gate_y_m, gate_speed_m_s, int(gate_direction), tracker, cruise_speed_m_s, energy_set, seed, camera_rate_hz, velocity_model, max_sim_time_s,
                           latency, renderer, camera_after_commit, commit_rule)
    opts = resolve_outputs(FlyOptions(clock=clock, record=record, record_frames=record_frames, rrd=rrd, procs=procs, in_process=in_process, run_id=run_id,
                                      plot_path=plot_path, connect=connect, force=force))  # the overwrite rule, before anything starts
    try:
        report = run_flight(config, opts, progress=not as_json)
    except KeyboardInterrupt:
        if as_json:
            _emit_json({"interrupted": True, "success": False, "run_id": None if in_process else opts.run_id, "tracker": tracker, "seed": seed, "clock": clock,
                        "recording": opts.record, "rrd": opts.rrd, "plot": opts.plot_path})
        raise
    if as_json:
        _emit_json(report)
    elif not report["aborted"]:
        click.echo(_flight_line(report) + f"  [{report['clock']}, rtf {report['rtf']:.1f}x, run {report['run_id']}]")
        for what in ("recording", "rrd", "plot"):
            if report.get(what):
                click.echo(f"{what}: {report[what]}" + (f" (flight {report['recording_flight']} in it)" if what == "recording" and report.get("recording_flight") is not None else ""))
    _verdict(report, strict)


def _flight_partners(ctx: click.Context, record) -> None:
    """The options of `fly` and `demo` that do nothing without a partner."""
    needs(ctx, "record_frames", record is not None, "--record (it keeps every camera image of the recording)")


def _behind_text(report: dict) -> str:
    """What a realtime flight that fell behind lost: its late ticks and its drops by stage."""
    drops = {k: n for k, n in report["dropped"].items() if n}
    return (f"rtf {report['rtf']:.3f}, {report['late_ticks']} ticks late (max {report['max_late_ms']:.1f} ms at {report.get('max_late_at_s', 0.0):.2f} s), "
            f"dropped {sum(drops.values())}" + (f" ({', '.join(f'{k} {n}' for k, n in sorted(drops.items()))})" if drops else "")
            + (f", unreported: {', '.join(report['unreported'])}" if report.get("unreported") else ""))


def _verdict(report: dict, strict: bool = False) -> None:
    """Exit code and stderr line of a flight (see EXIT_CODES): aborted 3, behind 4 with `strict`
    (before failed: a flight that fell behind was not flown in real time), failed 1; behind is
    warned either way."""
    if report["aborted"]:
        raise FlightAborted(f"flight aborted: {report['reason']}", report["service"])
    if report.get("behind"):
        click.echo(f"evplanner: warning: the pipeline fell behind real time ({_behind_text(report)})", err=True)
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


def _flight_line(report: dict) -> str:
    verdict = "SUCCESS" if report["success"] else "FAILURE"
    t_traj = report["t_traj_s"]
    lat = report["detection_latency_ms"]
    speed = "" if report["v_pred_m_s"] is None else f" v={report['v_pred_m_s']:.2f} m/s"
    perception = f"perception={report['perception_time_s']:.2f} s " + (
        f"latency p50/p99={lat['p50']:.1f}/{lat['p99']:.1f} ms ({report['detections_used']} detections) " if lat["p50"] is not None else ""
    )
    return (
        f"{report['tracker']:>6} {verdict}: crossed inside={report['crossed_inside']} collided={report['collided']} "
        f"energy={report['energy_j']:.1f} J (hover {report['hover_energy_j']:.1f} J) "
        f"flight={report['flight_time_s']:.2f} s hover={report['hover_time_s']:.2f} s {perception}"
        f"t_traj={'-' if t_traj is None else f'{t_traj:.2f}'} s{' (lengthened)' if report['t_traj_lengthened'] else ''} "
        f"[{report['velocity_model']}{speed}{', FELL BACK to the fixed speed' if report['velocity_fallback'] else ''}] "
        f"clearance={report['min_clearance_m']:.3f} m"
    )


@cli.command(epilog=exit_codes_help(0, 1, 2, 3))  # lockstep: never behind
@_scenario_options
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object with both flights.")
@click.pass_context
def demo(ctx, depth_m, drone_y_m, gate_y_m, gate_direction, seed, record, record_frames, rrd, force, procs, velocity_model, as_json):
    """EV-Planner (event camera + SNN) and Depth-Planner on the same scenario, over the Zenoh services."""
    from evplanner.experiments.flights import FlyOptions, flight_config, resolve_outputs, run_demo

    _flight_partners(ctx, record)
    config = flight_config(depth_m, drone_y_m, gate_y_m, 0.8, int(gate_direction), "ev", 3.0, "public_code", seed, velocity_model=velocity_model)
    report = run_demo(config, resolve_outputs(FlyOptions(record=record, record_frames=record_frames, rrd=rrd, procs=procs, force=force)))
    if as_json:
        _emit_json(report)
    else:
        click.echo(f"scenario: depth {depth_m:g} m, drone y {drone_y_m:+g} m, gate y {gate_y_m:+g} m moving {int(gate_direction):+d} at 0.8 m/s (seed {seed})")
        for r in report["flights"].values():
            click.echo(_flight_line(r))
        ev, dp = report["flights"]["ev"], report["flights"]["depth"]
        click.echo(f"EV vs Depth: energy {ev['energy_j'] - dp['energy_j']:+.1f} J, hover {ev['hover_time_s'] - dp['hover_time_s']:+.2f} s")
        for what in ("recording", "rrd"):
            if report.get(what):
                click.echo(f"{what}: {report[what]}")
    for r in report["flights"].values():
        _verdict(r)


@cli.group()
def energy() -> None:
    """The brushless-DC motor energy model."""


@energy.command("hover")
@click.option("--set", "set_name", type=click.Choice(sorted(ENERGY_SETS)), default="public_code", show_default=True, help="Parameter set.")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def energy_hover(set_name, as_json):
    """Power drawn by the four motors while the Bebop 2 hovers."""
    from evplanner.energy import hover_power_w
    from evplanner.energy.params import energy_set

    params = energy_set(set_name)
    p = hover_power_w(energy=params)
    if as_json:
        _emit_json({"power_w": p, "set": params.name})
    else:
        click.echo(f"hover power ({params.name}): {p:.2f} W")


@cli.command()
@click.option("--gate-speed", "gate_speed_m_s", type=float, default=0.8, show_default=True)
@click.option("--cruise-speed", "cruise_speed_m_s", type=float, default=3.0, show_default=True)
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None, help="Write a PNG of energies per configuration.")
@force_option("an existing --plot file")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object with every flight.")
def table(gate_speed_m_s, cruise_speed_m_s, plot_path, force, as_json):
    """Oracle flights over every start configuration of the paper's success-rate table."""
    from evplanner.experiments.flights import run_table

    if plot_path:
        check_output(plot_path, force=force)
    report = run_table(gate_speed_m_s, cruise_speed_m_s, plot_path, progress=not as_json)
    if as_json:
        _emit_json(report)
        return
    for row in report["rows"]:
        click.echo(
            f"{row['config']:>10} drone_y={row['drone_y_m']:+.0f} gate_y={row['gate_y_m']:+.0f} dir={row['gate_direction']:+d} "
            f"{'ok ' if row['success'] else 'FAIL'} E={row['energy_j']:.1f} J t_traj={row['t_traj_s']:.2f} s"
        )
    click.echo(f"success {report['successes']}/{report['flights']}")


@cli.command()
@click.option("-f", "--file", "compose_file", default="compose.yaml", show_default=True, type=click.Path(exists=True, dir_okay=False))
@run_option(help_text="Sets EVP_RUN for the processes (default: the file's default).")
@click.option("--logs", "log_dir", default=None, help="Folder for the per-process logs (default recordings/up-<time>/logs).")
@click.option("--quiet", is_flag=True, help="Do not echo the processes' output.")
def up(compose_file, run_id, log_dir, quiet):
    """Start the processes of a compose.yaml (process-compose schema) and supervise them until Ctrl-C.

    One supervisor per pipeline: while one runs, another on the same state file, run or router
    port refuses (exit 3) and leaves it alone. Ctrl-C, SIGTERM and SIGHUP (closing the terminal)
    stop every process; if this one is killed outright, its processes get SIGTERM from the kernel."""
    import time as _time
    from pathlib import Path

    from evplanner.errors import InfrastructureError
    from evplanner.runtime.supervisor import Supervisor, check_routers, claim_pipeline, load_compose

    specs = load_compose(compose_file)
    if run_id:
        os.environ["EVP_RUN"] = run_id
    routers = check_routers(specs)
    with claim_pipeline(STATE_FILE, routers) as claim:  # refuses, in one line, while another runs this pipeline
        folder = Path(log_dir) if log_dir else Path("recordings") / f"up-{_time.strftime('%Y%m%d-%H%M%S')}" / "logs"
        sup = Supervisor(specs, folder, STATE_FILE, echo=not quiet, routers=routers)  # creates the folder of the logs
        if claim.stale is not None:
            click.echo(f"evplanner up: cleared the stale state of supervisor pid {claim.stale['supervisor_pid']} (not running)", err=True)
        click.echo(f"evplanner up: {len(specs)} processes from {compose_file}; logs in {folder}; state in {STATE_FILE}; Ctrl-C stops all", err=True)
        if sup.run():
            raise InfrastructureError(f"{sup.failure}; stopped everything")


STATE_FILE = os.environ.get("EVPLANNER_UP_STATE", "recordings/.up-state.json")


@cli.command()
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default="certs", show_default=True, help="Folder for the PEM files.")
@run_option("demo", help_text="Run id: each service's certificate is named <service>.<run>.")
@click.option("--host", "hosts", multiple=True, help="Another name or address the router is reached at (repeatable; loopback is always in).")
@force_option("existing certificates and keys in the folder (a deployed CA stops matching)")
@click.option("--json", "as_json", is_flag=True)
def certs(out_dir, run_id, hosts, force, as_json):
    """A small CA, a router certificate and one per service (EC P-256, keys 0600), for a TLS bus."""
    from evplanner.bus.certs import make_certs
    from evplanner.runtime.security import identities

    report = make_certs(out_dir, run_id, identities(), list(hosts), force=force)  # the table's services, client, observer
    if as_json:
        _emit_json(report)
        return
    click.echo(f"wrote a CA, the router's and {len(report['files']) - 2} services' certificates to {report['folder']} "
               f"(router reachable as {', '.join(report['router_hosts'])}; keys are 0600)")


@cli.command()
@click.option("-o", "--output", default=None, type=click.Path(dir_okay=False), help="Write it here (default: print it).")
@click.option("--only", "only", default=None, metavar="SERVICE[,SERVICE..]",
              help="Just these services: the compose file of one host of a multi-host set-up (docs/multihost.md).")
@force_option("an existing -o file (e.g. the checked-in compose.yaml)")
def compose(output, only, force):
    """compose.yaml (process-compose's schema) generated from the dataflow table; `-o compose.yaml --force` refreshes the checked-in one."""
    from evplanner.runtime.supervisor import compose_text

    if output is not None:
        check_output(output, force=force)
    text = compose_text(None if only is None else [n.strip() for n in only.split(",") if n.strip()])
    if output is None:
        click.echo(text, nl=False)
        return
    from evplanner.safepath import atomic_output

    with atomic_output(output) as tmp:
        tmp.write_text(text)
    click.echo(f"wrote {output}")


@cli.command()
@click.option("--state", "state_file", default=None, help="Supervisor state file (default recordings/.up-state.json).")
@click.option("--json", "as_json", is_flag=True, help="Per process: pid, state, ready, restarts, exit code, the supervisor's event times.")
def ps(state_file, as_json):
    """What `evplanner up` runs: each process, its pid, state, readiness and restarts.

    STATE is one of pending, running, restarting, exited, failed, stopped (see evplanner/runtime/supervisor.py);
    READY is yes only for a running process. A state file whose supervisor died without stopping its
    processes is "stale": only those whose pid still runs (the same process, by its start time) are running."""
    from evplanner.runtime.supervisor import read_state

    state = read_state(state_file or STATE_FILE)
    if as_json:
        _emit_json(state)
        return
    if state["supervisor_stale"]:
        alive = [n for n, p in state["processes"].items() if p["running"]]
        click.echo(f"stale: supervisor pid {state['supervisor_pid']} is not running (it did not stop its processes; "
                   f"{'still running: ' + ', '.join(alive) if alive else 'none of them runs'})")
    else:
        click.echo(f"supervisor pid {state['supervisor_pid']} {'running' if state['supervisor_alive'] else 'NOT RUNNING'}")
    procs = state["processes"]
    w = max([len("NAME"), *(len(n) for n in procs)])
    click.echo(f"{'NAME':<{w}}  {'PID':>8}  {'STATE':<10}  {'READY':<5}  RESTARTS")
    for name, p in procs.items():
        click.echo(f"{name:<{w}}  {p['pid'] or '-':>8}  {p['state']:<10}  {'yes' if p['ready'] else 'no':<5}  {p['restarts']}")


@cli.command(epilog="\b\nExit codes:\n  0  every flight succeeded as its single run does, no recording gaps\n  1  a flight failed, differed from its "
                    "earlier or in-process run, or a recording has gaps\n  2  usage error\n  3  the pipeline could not start or went away")
@click.option("--flights", type=click.IntRange(1), default=10, show_default=True, help="Lockstep flights back to back on one pipeline.")
@click.option("--tracker", type=click.Choice(["ev", "depth"]), default="ev", show_default=True, help="Gate perception of every flight.")
@click.option("--connect", default=None, help="Fly on a running `evplanner up` through this router (default: start one of compose.yaml, stop it after).")
@run_option(help_text="With --connect: its run id.")
@click.option("--state", "state_file", default=None, help="With --connect: its supervisor state file, for the pids (default recordings/.up-state.json).")
@click.option("--check", type=click.IntRange(0), default=3, show_default=True, help="Compare the first N flights with the in-process reference flight.")
@click.option("--baseline", type=click.IntRange(1), default=10, show_default=True, help="Growth is measured from this flight on (the first ones warm caches).")
@click.option("-o", "--output", "json_path", type=click.Path(dir_okay=False), default=None, help="Also write the JSON report here, rewritten after every flight.")
@click.option("--keep-recordings", is_flag=True, help="Keep the flights' MCAP files of a pipeline this started (default: deleted once counted).")
@force_option("an existing -o file")
@click.option("--json", "as_json", is_flag=True, help='Print {"flights": [{"success", "rss_mb": {SERVICE: MB}, "fds": {SERVICE: N}, ...}], "recording_gaps": N, ...}.')
def soak(flights, tracker, connect, run_id, state_file, check, baseline, json_path, keep_recordings, force, as_json):
    """Fly N flights back to back on one `up` pipeline; per service RSS and open fds after each, recording gaps, outcomes.

    Flight i flies the paper's start configuration i % 66 with seed (i // 66) % 2; a config flown
    before must give the identical outcome. Progress goes to stderr; the table (or --json) to stdout."""
    from evplanner.runtime.soak import format_table
    from evplanner.runtime.soak import soak as run_soak

    if connect is None and (run_id is not None or state_file is not None):
        raise ConfigError("--run and --state go with --connect")
    if json_path:
        check_output(json_path, force=force)
    report = run_soak(flights, tracker, connect=connect, run_id=run_id, state_file=state_file or (STATE_FILE if connect else None), json_path=json_path,
                      check=check, baseline=baseline, progress=True, keep_recordings=keep_recordings)
    if as_json:
        _emit_json(report)
    else:
        click.echo(format_table(report))
    s = report["summary"]
    if s["successes"] < s["flights"] or s["mismatches"] or report["recording_gaps"]:
        raise click.exceptions.Exit(1)


@cli.command()
@click.argument("service")
@run_option("demo")
@click.option("--connect", default=None, help="Router endpoint (default tcp/127.0.0.1:7447 or EVPLANNER_ZENOH_CONNECT).")
@click.option("--timeout", "timeout_s", type=float, default=2.0, show_default=True)
def alive(service, run_id, connect, timeout_s):
    """Exit 0 if SERVICE of the run has its liveliness token up (a readiness probe)."""
    from evplanner.bus.config import OBSERVER_IDENTITY, connect_endpoints, open_client
    from evplanner.bus.keys import alive_key

    session = open_client(connect_endpoints(connect), connect_timeout_s=timeout_s, identity=OBSERVER_IDENTITY, run_id=run_id)
    try:
        replies = list(session.liveliness().get(alive_key(run_id, service), timeout=timeout_s))
    finally:
        session.close()
    if not any(r.ok is not None for r in replies):
        raise EvplannerError(f"{service} of run {run_id} is not alive")


@cli.command()
@run_option(required=True, help_text="Run id to record (evp/<run>/**).")
@click.option("-o", "--output", default=None, help="MCAP file (default recordings/<run>.mcap).")
@click.option("--connect", default=None, help="Router endpoint.")
@click.option("--split", type=click.Choice(["none", "flight"]), default="none", show_default=True, help="flight: a new file <stem>_<n>.mcap at each flight's reset.")
@click.option("--max-size", "max_size_mb", type=click.FloatRange(min=0, min_open=True), default=None, metavar="MB", help="A new file when the current one passes MB (like --max-bag-size).")
@click.option("--frame-rate", "frame_rate_hz", type=click.FloatRange(min=0), default=10.0, show_default=True, metavar="HZ",
              help="Keep camera images at this rate (0: none); every frame's pose and ground truth are kept.")
@click.option("--record-frames", is_flag=True, help="Keep every camera image (replaying the event sensor needs them).")
@force_option("an existing -o file (unsplit)")
@click.pass_context
def record(ctx, run_id, output, connect, split, max_size_mb, frame_rate_hz, record_frames, force):
    """Record every stream of a running pipeline to MCAP until Ctrl-C (like `ros2 bag record -a`)."""
    from evplanner.bus.config import connect_endpoints
    from evplanner.bus.keys import check_run_id
    from evplanner.runtime.services import main as run_service

    if record_frames and _given(ctx, "frame_rate_hz"):
        raise click.UsageError("--record-frames keeps every image: give it or --frame-rate, not both", ctx)
    needs(ctx, "force", split == "none" and not max_size_mb, "an unsplit recording (split files are never overwritten: <stem>_<n>.mcap)")
    if split == "none" and not max_size_mb:
        path = output or f"recordings/{check_run_id(run_id)}.mcap"
        from evplanner.safepath import check_outputs

        check_outputs([path, path + ".part"], force=force)
    connect_endpoints(connect)
    argv = ["--run", run_id, *(["--output", output] if output else []), *(["--connect", connect] if connect else []), "--split", split,
            *(["--max-size", str(max_size_mb)] if max_size_mb else []), "--frame-rate", str(frame_rate_hz),
            *(["--record-frames"] if record_frames else []), *(["--force"] if force else [])]
    code = run_service("recorder", argv)
    if code:
        raise EvplannerError("recorder failed")


@cli.command()
@click.argument("experiment", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default=None, help="Results folder (default results/<experiment>; with --smoke results-smoke/<experiment>-smoke).")
@click.option("--runs", type=click.IntRange(1), default=None, help="Runs per grid point (default: the experiment's).")
@workers_option(1, "Worker processes (or Ray actors), each with its own pipeline.")
@click.option("--ray", "ray_address", is_flag=False, flag_value="local", default=None, metavar="[ADDRESS|local]",
              help="Run the flights as Ray tasks: `local` starts a Ray instance on loopback, ADDRESS joins a cluster (ray start --head).")
@click.option("--smoke", is_flag=True, help="A few flights only: one run, each grid's first and last values (every tracker), one start point.")
@click.option("--json", "as_json", is_flag=True)
def sweep(experiment, out_dir, runs, workers, ray_address, smoke, as_json):
    """Fly an experiment's grid (a TOML file under experiments/); resumable: a restarted sweep flies only what is missing."""
    from pathlib import Path

    from evplanner.experiments.sweep import load_experiment, run_sweep

    name = load_experiment(experiment).name + ("-smoke" if smoke else "")
    out_dir = out_dir or str(Path("results-smoke" if smoke else "results") / name)  # a smoke run never lands among the full results
    report = run_sweep(experiment, out_dir, workers=workers, runs=runs, progress=not as_json, ray_address=ray_address, smoke=smoke)
    if as_json:
        _emit_json(report)
    else:
        click.echo(f"{report['experiment']}: {report['successes']}/{report['flights']} succeeded ({report['flown_now']} flown now, "
                   f"{report['wall_time_s']:.0f} s); table: {report['csv']}, {report['parquet']}")


@cli.command()
@click.argument("results", type=click.Path(exists=True, file_okay=False), default="results")
@click.option("-o", "--output", "out", type=click.Path(dir_okay=False), default=None,
              help="The Markdown report (default docs/<RESULTS folder's name>.md: docs/results.md for results/); its PNGs go in the folder of the same stem beside it.")
@click.option("--readme", type=click.Path(exists=True, dir_okay=False), default=None, help="Also put the headline table in this README (under its headline mark; needs --force).")
@force_option("an existing report, its figures and --readme")
@click.option("--check", "check_n", type=click.IntRange(1), default=None, metavar="N",
              help="Instead: fly N rows of the results again (spread over experiments and trackers) and exit 1 unless each comes back "
                   "bit-identical on the machine that flew it, or within 1e-9 relative with the same outcome on another.")
@click.option("--json", "as_json", is_flag=True)
@click.pass_context
def report(ctx, results, out, readme, force, check_n, as_json):
    """Write the results report (Markdown and PNGs) from experiment results alone, beside the paper's figures."""
    from pathlib import Path

    from evplanner.experiments.report import default_output, update_readme, write_report
    from evplanner.safepath import check_outputs

    if check_n is not None:
        for name in ("out", "readme", "force"):
            needs(ctx, name, False, "a report to write (--check only flies)", flag={"out": "-o"}.get(name))
        from evplanner.experiments.check import check, mismatch_lines

        rep = check(results, check_n, progress=not as_json)
        if as_json:
            _emit_json(rep)
        for line in mismatch_lines(rep):
            click.echo(f"evplanner: mismatch: {line}", err=True)
        if not as_json:
            same = sum(r["same_machine"] for r in rep["rows"])
            click.echo(f"{rep['checked']} rows flown again ({same} on the machine that flew them): {rep['mismatches']} mismatch(es)")
        sys.exit(1 if rep["mismatches"] else 0)
    out = out or str(default_output(results))
    check_outputs([out, Path(out).with_suffix(""), readme], force=force)  # before any figure is drawn
    summary = write_report(results, out)
    if readme:
        update_readme(readme, Path(out).read_text())
    if as_json:
        _emit_json(summary)
    else:
        click.echo(f"{summary['report']}: {len(summary['experiments'])} experiments, {summary['flights']} flights, {len(summary['figures'])} figures")


def _decoded_metadata(report: dict) -> dict:
    """`info`'s report with the metadata values that hold JSON (the recorder's summary) as objects,
    not as JSON inside a string."""
    import json

    def value(v):
        if isinstance(v, str) and v[:1] in "{[":
            try:
                return json.loads(v)
            except ValueError:
                return v
        return v

    return {**report, "metadata": {name: {k: value(v) for k, v in rec.items()} for name, rec in report["metadata"].items()}}


@cli.command()
@click.argument("path", type=click.Path(exists=True, dir_okay=False))
@click.option("--json", "as_json", is_flag=True)
def info(path, as_json):
    """Streams, schemas, message counts, duration and metadata of a recording (like `ros2 bag info`)."""
    from evplanner.io.recording import info as mcap_info

    report = mcap_info(path)
    if as_json:
        _emit_json(_decoded_metadata(report))
        return
    click.echo(f"file:      {report['path']}{'' if report['complete'] else '  (INCOMPLETE: run evplanner recover)'}")
    click.echo(f"duration:  {report['sim_duration_s']:.2f} s sim, {report['wall_duration_s']:.2f} s wall   messages: {report['messages']}   "
               f"size: {report['bytes'] / 1e6:.2f} MB ({report['payload_bytes'] / 1e6:.2f} MB before compression)")
    for topic, st in report["streams"].items():
        click.echo(f"  {topic:<45} {st['messages']:>7} {st['bytes'] / 1e6:>9.2f} MB  {st['schema']} ({st['schema_encoding']}, {st['message_encoding']})")
    for name in report["metadata"]:
        click.echo(f"  metadata: {name}")


@cli.command()
@click.argument("mcap_path", type=click.Path(exists=True, dir_okay=False))
@run_option(help_text="Run id to publish under (evp/<run>/...); not with --through.")
@click.option("--connect", default="tcp/127.0.0.1:7447", show_default=True, help="Router endpoint (not with --through: it starts its own).")
@click.option("--through", multiple=True, metavar="SERVICE",
              help="Replay through live copies of this service (repeatable, e.g. tracker_ev) on a private router, record to -o, diff their outputs against the recorded ones.")
@click.option("-o", "--output", "out", type=click.Path(dir_okay=False), default=None, help="With --through: the new recording (default REC.through-SERVICE.mcap).")
@click.option("--rate", type=float, default=1.0, show_default=True, help="Playback speed factor (0: as fast as possible; log times are sim time in lockstep).")
@click.option("--skip", multiple=True, help="Stream to leave out (repeatable), e.g. --skip track/ev to let a live tracker answer.")
@click.option("--only", multiple=True, help="Only these streams (repeatable).")
@click.option("--start", "start_s", type=float, default=0.0, show_default=True, help="Skip the first seconds of the recording.")
@click.option("--loop", "loops", type=click.IntRange(1), default=1, show_default=True, help="Play it this many times.")
@force_option("an existing -o recording (with --through)")
@click.option("--json", "as_json", is_flag=True)
def replay(mcap_path, run_id, connect, through, out, rate, skip, only, start_s, loops, force, as_json):
    """Republish a recording on Zenoh with its original timing (like `ros2 bag play`), or through live services (--through)."""
    from evplanner.bus.config import connect_endpoints
    from evplanner.bus.keys import check_run_id
    from evplanner.io.replay import replay as run
    from evplanner.runtime.through import replay_through

    if through:
        if run_id or skip or only or start_s or loops != 1:
            raise ConfigError("--through replays the whole recording on its own router: no --run, --skip, --only, --start or --loop")
        if out:
            check_output(out, mcap_path, force=force)
        report = replay_through(mcap_path, list(through), out, rate, progress=not as_json, force=force)
        for warning in report["warnings"]:
            click.echo(f"evplanner: warning: {warning}", err=True)
        if as_json:
            _emit_json(report)
            return
        for s, d in report["streams"].items():
            verdict = "identical" if d["identical"] else f"differ from #{d['first_difference']}"
            click.echo(f"{s}: {d['live']} live vs {d['recorded']} recorded, {verdict}")
        click.echo(f"recorded to {report['output']}; unexpected sequence gaps: {report['unexpected_gaps']} (the input had {report['gaps_in_input']})")
        if not report["identical"]:  # it ran: a finding, not a usage error (like report --check's mismatches)
            click.echo(f"evplanner: error: the live outputs differ from the recorded ones: {report['difference']}", err=True)
            raise click.exceptions.Exit(1)
        return
    if out or force:
        raise ConfigError(f"{'-o' if out else '--force'} needs --through (a plain replay only publishes)")
    if not run_id:
        raise ConfigError("--run is required (the run id to publish under), or use --through")
    report = run(mcap_path, check_run_id(run_id), connect_endpoints(connect), rate, skip, only, start_s, loops, progress=not as_json)
    for warning in report["warnings"]:
        click.echo(f"evplanner: warning: {warning}", err=True)
    if as_json:
        _emit_json(report)
        return
    click.echo(f"replayed {report['messages']} messages on {len(report['streams'])} streams under evp/{run_id}/")


@cli.group()
def topic() -> None:
    """Look at a running pipeline's streams, like `ros2 topic`: list, echo, hz, pub."""


def _topic_options(f):
    """--connect and --run, shared by the topic commands."""
    f = click.option("--run", "--run-id", "run_id", default=None, envvar="EVP_RUN",
                     help="Run id (default: EVP_RUN, else the one run alive on the router, or on a secured bus the run its credentials are for; "
                          "`evplanner up` uses demo).")(f)
    return click.option("--connect", default=None, help="Router endpoint (default tcp/127.0.0.1:7447 or EVPLANNER_ZENOH_CONNECT).")(f)


@topic.command("list")
@_topic_options
@click.option("--window", "window_s", type=click.FloatRange(min=0, min_open=True), default=2.0, show_default=True, metavar="S",
              help="Listen this many seconds for what is published.")
@click.option("--json", "as_json", is_flag=True, help="One object per stream: key, run, stream, type, declared, status, messages, rate_hz, publishers, alive_publishers.")
def topic_list_cmd(connect, run_id, window_s, as_json):
    """Every stream of the run (no --run: of every run alive): active ones with their rate, declared silent ones, undeclared ones seen;
    then the run's services alive. Between flights every stream is silent."""
    from evplanner.io.topic import format_list, format_services, topic_list

    services: dict[str, set[str]] = {}
    rows = topic_list(connect, run_id, window_s, services=services)
    if as_json:
        _emit_json(rows)
    else:
        click.echo(format_list(rows) + "\n" + format_services(services))


@topic.command("echo")
@click.argument("key")
@_topic_options
@click.option("--count", type=click.IntRange(min=1), default=None, metavar="N", help="Stop after N messages (default: until Ctrl-C).")
@click.option("--json", "as_json", is_flag=True, help="One JSON line per message: {key, type, msg}.")
@click.option("--full-arrays", is_flag=True, help="Print array values too (default: dtype, shape and size only).")
@click.option("--timeout", "timeout_s", type=click.FloatRange(min=0, min_open=True), default=None, metavar="S",
              help="Give up after S seconds without a message (default: wait; a router that goes away always ends it).")
def topic_echo_cmd(key, connect, run_id, count, as_json, full_arrays, timeout_s):
    """Print the decoded messages on KEY: a stream (sim/state) of the run, or a key expression (evp/<run>/track/*)."""
    from evplanner.io.topic import topic_echo

    for echoed in topic_echo(connect, key, count, as_json, timeout_s, run_id=run_id, full_arrays=full_arrays):
        click.echo(echoed.text)


@topic.command("hz")
@click.argument("key")
@_topic_options
@click.option("--window", "window_s", type=click.FloatRange(min=0, min_open=True), default=5.0, show_default=True, metavar="S",
              help="Measure over S seconds from the first message (after --skip).")
@click.option("--timeout", "timeout_s", type=click.FloatRange(min=0, min_open=True), default=10.0, show_default=True, metavar="S",
              help="Give up if no message comes within S seconds.")
@click.option("--skip", "skip_s", type=click.FloatRange(min=0), default=0.0, show_default=True, metavar="S",
              help="Open the window S seconds after the first message (leaves a start-up burst out).")
@click.option("--json", "as_json", is_flag=True, help="key, messages, window_s, rate_hz, min_s, max_s, std_s.")
def topic_hz_cmd(key, connect, run_id, window_s, timeout_s, skip_s, as_json):
    """The receive rate of KEY (mean Hz; min, max and std of the intervals), like `ros2 topic hz`.

    A stream carries data only while a flight flies (`evplanner fly --connect ...`): between flights
    it waits --timeout seconds for the first message, then fails (exit 3)."""
    from evplanner.io.topic import format_hz, topic_hz

    stats = topic_hz(connect, key, window_s, run_id=run_id, timeout_s=timeout_s, skip_s=skip_s)
    if as_json:
        _emit_json(stats.as_dict())
    else:
        click.echo(format_hz(stats))


@topic.command("pub")
@click.argument("key")
@click.argument("message_json", metavar="MESSAGE_JSON")
@_topic_options
@click.option("--type", "type_name", default=None, metavar="TYPE",
              help="The message's type (e.g. Reset); required for a key the stream table does not declare, else it must be the table's.")
@click.option("--once", is_flag=True, help="Publish one message and exit (the default; accepted as `ros2 topic pub --once` spells it).")
@click.option("--wait", "wait_s", type=click.FloatRange(min=0), default=1.0, show_default=True, metavar="S",
              help="Wait up to S seconds for a subscriber to match before publishing.")
@click.option("--json", "as_json", is_flag=True, help="Print what was sent: {key, type, matched, msg}.")
def topic_pub_cmd(key, message_json, connect, run_id, type_name, once, wait_s, as_json):
    """Publish one message on KEY (a stream such as ctl/reset, or evp/<run>/...), like `ros2 topic pub --once`.

    MESSAGE_JSON is validated against the stream's type of record (evplanner/messages.py; a missing
    header is {"stamp_s": 0, "tick": 0}); an invalid one is refused (exit 2) and nothing is sent. On a
    secured bus (EVP_TLS_DIR) the client identity may put only on ctl/reset and sim/outcome: any other
    key is refused here, since the router would drop it silently."""
    from evplanner.bus.config import CLIENT_IDENTITY
    from evplanner.io.topic import topic_pub
    from evplanner.runtime.security import stream_owners

    sent = topic_pub(connect, key, message_json, type_name, run_id=run_id, wait_s=wait_s, client_streams=stream_owners()[CLIENT_IDENTITY])
    if as_json:
        _emit_json(sent.as_dict())
    else:
        who = "" if sent.matched else " (no subscriber matched it)"
        click.echo(f"published one {type(sent.msg).__name__} on {sent.key}{who}")


@cli.command()
@click.argument("path", type=click.Path(exists=True, dir_okay=False))
@click.option("--dry-run", is_flag=True, help="Print what would be converted and the viewer command; convert nothing, start nothing.")
def view(path, dry_run):
    """Open a recording in the Rerun viewer, on the evplanner layout.

    A .rrd opens as it is; an .mcap through its sibling <stem>.rrd, converted first if there is
    none (an existing one, e.g. the run's live mirror, is opened, never overwritten). Waits for
    the viewer to close. Rerun's analytics are off in the viewer (CI=1; FORCE_RERUN_ANALYTICS=1
    sends them)."""
    import shlex

    from evplanner.errors import InfrastructureError
    from evplanner.io.viewer import open_viewer

    plan = open_viewer(path, dry_run=True)
    if dry_run:
        if plan.convert_from is not None:
            click.echo(f"would convert {plan.convert_from} into {plan.rrd}")
        click.echo(shlex.join([*(f"{k}={v}" for k, v in plan.env.items()), *plan.command]))
        return
    if plan.convert_from is not None:
        click.echo(f"converting {plan.convert_from} into {plan.rrd}", err=True)
    done = open_viewer(path)
    if done.returncode:
        raise InfrastructureError(f"the Rerun viewer exited with status {done.returncode} (no display? copy {done.rrd} to a machine with one)")


@cli.command()
@click.argument("mcap_path", type=click.Path(exists=True, dir_okay=False))
@click.option("--foxglove", "to_foxglove", is_flag=True, help="Foxglove's well-known schemas: images, transforms, 3-D scene, JSON plot channels.")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="MCAP file to write.")
@force_option()
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object: channels with their counts, bad and unused messages.")
def export(mcap_path, to_foxglove, output, force, as_json):
    """Rewrite a recording for another viewer (--foxglove: a file Foxglove opens with images, 3-D and plots)."""
    from evplanner.io.foxglove import export_foxglove

    if not to_foxglove:
        raise ConfigError("export: choose the format (--foxglove)")
    r = export_foxglove(mcap_path, output, progress=not as_json, force=force)
    if as_json:
        _emit_json(r)
        return
    click.echo(f"exported {r['messages']} messages on {len(r['channels'])} channels into {r['output']} (from {r['source_messages']}: "
               f"{r['bad']} bad, {sum(r['unused'].values())} with nothing to show)" + ("" if r["complete"] else "  (source INCOMPLETE: run evplanner recover)"))


@cli.command()
@click.argument("recordings", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default=None, help="Folder for compare.md and the PNGs (default REC.compare/).")
@force_option("an existing compare.md and its PNGs")
@click.option("--json", "as_json", is_flag=True)
def compare(recordings, out_dir, force, as_json):
    """EV vs Depth from recordings: latency (p50/p90/p99, CDF), detection rate, IoU and lateral error, perception time, energy."""
    from pathlib import Path

    from evplanner.experiments.compare import compare as run

    folder = Path(out_dir) if out_dir else Path(recordings[0]).with_suffix(".compare")  # compare's own default
    for inp in recordings:
        check_output(folder, inp, force=True)
    check_output(folder / "compare.md", *recordings, force=force)

    report = run(list(recordings), out_dir)
    if as_json:
        _emit_json(report)
        return
    with open(report["table"]) as f:
        click.echo(f.read(), nl=False)
    click.echo(f"table: {report['table']}; plots: {', '.join(report['figures'])}")


@cli.command()
@click.argument("mcap_path", type=click.Path(exists=True, dir_okay=False))
@click.option("--json", "as_json", is_flag=True)
def retrack(mcap_path, as_json):
    """Replay a recording's events and depth frames through both trackers; score them against its ground truth."""
    from evplanner.experiments.retrack import retrack as run

    report = run(mcap_path)
    if not report["flights"]:
        raise EvplannerError(f"{mcap_path}: no flight with sensor data (record a perception flight: fly --tracker ev --record)")
    if not report["complete"]:  # what was read is scored and printed; the exit code says it was not all (a truncated file reads as 2 elsewhere)
        for warning in report["warnings"]:
            click.echo(f"evplanner: warning: {warning}", err=True)
    if as_json:
        _emit_json(report)
        if not report["complete"]:
            sys.exit(2)
        return
    for seq, f in report["flights"].items():
        for name in ("ev", "depth"):
            r = f[name]
            iou_txt = "-" if r["mean_iou"] is None else f"{r['mean_iou']:.3f}"
            lat_txt = "-" if r["lateral_error_m"] is None else f"{r['lateral_error_m']:.3f} m"
            lat = r["latency_ms"]
            click.echo(
                f"flight {seq} ({f['tracker_flown']}) {name:>5}: {r['detections']} detections ({r['identical']}/{r['recorded_detections']} as recorded), "
                f"mean IoU {iou_txt}, lateral {lat_txt}, latency p50/p99 {lat['p50'] or 0:.1f}/{lat['p99'] or 0:.1f} ms"
            )
    if not report["complete"]:
        sys.exit(2)


@cli.command()
@click.argument("broken", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="The complete MCAP file to write.")
@force_option()
def recover(broken, output, force):
    """Salvage a recording whose writer was killed: every complete chunk goes into a new, complete file."""
    from evplanner.io.recording import recover as mcap_recover

    check_output(output, broken, force=force)
    r = mcap_recover(broken, output)
    click.echo(f"recovered {r['messages']} messages into {r['path']}")


@cli.command()
@click.argument("mcap_path", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help=".rrd file to write")
@force_option()
def convert(mcap_path, output, force):
    """Convert an MCAP recording to a Rerun .rrd file (Rerun cannot decode our msgpack channels)."""
    from evplanner.io.viewer import mcap_to_rrd

    check_output(output, mcap_path, force=force)
    n = mcap_to_rrd(mcap_path, output)
    click.echo(f"converted {n} messages into {output}")


@cli.command()
@click.option("--check", is_flag=True, help="Exit non-zero if schemas/ differs from the message Structs.")
@click.option("--out", "out_dir", default=None, help="Folder (default: the repository's schemas/).")
@force_option("existing schema files (the checked-in schemas/ are regenerated with --force)")
@click.pass_context
def schemas(ctx, check, out_dir, force):
    """Generate the JSON Schemas of every message from evplanner.messages into schemas/."""
    from pathlib import Path

    from evplanner.io.schemas import DEFAULT_DIR, drift, generated, write
    from evplanner.safepath import check_outputs

    folder = Path(out_dir) if out_dir else DEFAULT_DIR
    needs(ctx, "force", not check, "a folder to write (--check only reads)")
    if check:
        stale = drift(folder)
        if stale:
            raise EvplannerError(f"schemas out of date in {folder}: {', '.join(stale)} (run evplanner schemas --force)")
        click.echo(f"schemas in {folder} are up to date")
        return
    check_outputs([folder / name for name in generated()], force=force)
    names = write(folder)
    click.echo(f"wrote {len(names)} schemas to {folder}")


@cli.group()
def bench() -> None:
    """Benchmarks (not tests): figures go to docs/benchmarks.md."""


@cli.group("eval")
def eval_group() -> None:
    """Evaluation harnesses."""


@eval_group.command("best")
@click.option("--depth", "depth_m", type=float, default=4.0, show_default=True, help="Distance to the gate plane (m).")
@click.option("--drone-y", "drone_y_m", type=float, default=0.0, show_default=True, help="Drone start Y (m).")
@click.option("--gate-y", "gate_y_m", type=float, default=2.0, show_default=True, help="Gate start Y (m).")
@click.option("--gate-direction", type=GATE_DIRECTION, default="-1", show_default=True, help="Gate start direction.")
@click.option("--gate-speed", "gate_speed_m_s", type=float, default=0.8, show_default=True, help="Gate speed (m/s).")
@seed_option(flight=True)
@click.option("--json", "as_json", is_flag=True)
def eval_best(depth_m, drone_y_m, gate_y_m, gate_direction, gate_speed_m_s, seed, as_json):
    """The best known flight of a start configuration: the whole flight solved as an optimal control
    problem (CasADi, IPOPT) with the gate's motion known at t = 0, then flown by the Lee controller
    in the usual loop. A local optimum, not a limit: no lower bound is claimed."""
    from evplanner.config import FlightConfig
    from evplanner.experiments.best import best_flight
    from evplanner.scenario import Scenario

    report = best_flight(Scenario(depth_m, drone_y_m, gate_y_m, gate_speed_m_s, int(gate_direction)), FlightConfig(seed=seed))
    report.pop("solution")
    report["seed"] = seed
    if as_json:
        _emit_json(report)
    elif not report["success"]:
        raise EvplannerError("no optimum of any bounce-free segment flew this start configuration through the gate")
    else:
        click.echo(f"best known flight: {report['energy_j']:.1f} J flown, {report['model_energy_j']:.1f} J in the model "
                   f"(crossing {report['crossing_offset_m']:.2f} m off-centre at {report['t_cross_s']:.2f} s; not a bound)")


@eval_group.command("tracking")
@click.option("--seconds", type=float, default=1.5, show_default=True, help="Hover time per depth.")
@seed_option("Seed of the sensors' noise and the backdrop.")
@click.option("--plot", "plot_path", default="recordings/tracking_iou.png", show_default=True, help="PNG of IoU vs depth.")
@force_option("an existing --plot file")
@click.option("--json", "as_json", is_flag=True)
def eval_tracking(seconds, seed, plot_path, force, as_json):
    """Hover at 2..6 m while the ring moves; EV (events + SNN) and depth trackers vs the ground-truth box."""
    from pathlib import Path

    from evplanner.experiments.plots import plot_tracking
    from evplanner.tracking.evaluate import evaluate_tracking

    if plot_path:
        check_output(plot_path, force=force)
    report = evaluate_tracking(seconds=seconds, seed=seed, progress=not as_json)
    if plot_path:
        Path(plot_path).parent.mkdir(parents=True, exist_ok=True)
        plot_tracking(report, plot_path)
    if as_json:
        _emit_json(report)
        return
    for name in ("ev", "depth"):
        for d, r in report[name].items():
            click.echo(f"{name:>5} {d:>3} m: mean IoU {r['mean_iou']:.3f} peak {r['peak_iou']:.3f} lateral {r['lateral_error_m']:.3f} m "
                       f"latency p50 {r['latency_ms_p50']:.1f} ms p99 {r['latency_ms_p99']:.1f} ms frames {r['frames']}")
    if plot_path:
        click.echo(f"plot: {plot_path}")


@eval_group.command("closed-loop")
@click.option("--seeds", type=click.IntRange(1), default=1, show_default=True, help="Seeds per flight of the table (66 flights each).")
@click.option("--trackers", default="oracle,ev,depth", show_default=True, help="Comma-separated trackers to fly.")
@workers_option(1, "Pipelines in parallel (one process each).")
@click.option("--velocity-model", type=VELOCITY_MODEL, default="fixed", show_default=True,
              help="What sets t_traj. Defaults to fixed (3 m/s), unlike `fly` (pgnn), so the trackers are compared on one speed and the table does not move when the network is retrained.")
@click.option("--configs", default="", help="Comma-separated start configurations to fly (e.g. d2/row0,d4/row1; default: all).")
@click.option("--max-per-config", type=click.IntRange(1), default=None, help="Fly only the first N flights of each configuration.")
@click.option("--compare", "compare_path", type=click.Path(exists=True, dir_okay=False), default=None,
              help="A reference run's JSON: exit 1 if any flown row differs from its row there (behaviour unchanged?).")
@click.option("--output", "output", default=None, help="Also write the JSON here.")
@click.option("--plot", "plot_path", default="recordings/closed_loop.png", show_default=True, help="PNG of success rate and energy per configuration.")
@force_option("an existing --output or --plot file")
@click.option("--json", "as_json", is_flag=True)
def eval_closed_loop(seeds, trackers, workers, velocity_model, configs, max_per_config, compare_path, output, plot_path, force, as_json):
    """Every start configuration of the paper's table flown by each tracker over Zenoh in lockstep."""
    from pathlib import Path

    from evplanner.experiments.closed_loop import run_closed_loop
    from evplanner.config import FlightConfig
    from evplanner.experiments.plots import plot_closed_loop

    names = tuple(t.strip() for t in trackers.split(",") if t.strip())
    bad = [t for t in names if t not in TRACKERS]
    if bad or not names:
        raise EvplannerError(f"unknown tracker(s) {', '.join(bad) or '(none)'} (choose from {', '.join(TRACKERS)})")
    FlightConfig(velocity_model=velocity_model)  # refuse a bad name before any flight
    from evplanner.safepath import check_outputs

    check_outputs([output, plot_path or None], *([compare_path] if compare_path else []), force=force)
    chosen = tuple(c.strip() for c in configs.split(",") if c.strip())
    report = run_closed_loop(seeds, names, workers, progress=not as_json, velocity_model=velocity_model, configs=chosen, max_per_config=max_per_config)
    if compare_path:
        import json

        from evplanner.experiments.closed_loop import compare_rows

        report["differences"] = compare_rows(report["rows"], json.loads(Path(compare_path).read_text())["rows"])
    if output:
        from evplanner.safepath import atomic_output

        with atomic_output(output) as tmp:
            tmp.write_bytes(_JSON.encode(report))
    if plot_path:
        Path(plot_path).parent.mkdir(parents=True, exist_ok=True)
        plot_closed_loop(report, plot_path)
    if as_json:
        _emit_json(report)
    for c in [] if as_json else report["configurations"]:
        cells = "  ".join(
            f"{t} {c[t]['successes']}/{c[t]['flights']} {c[t]['energy_j_mean'] or float('nan'):6.1f} J" for t in names
        )
        verdict = "" if "ev_within_one_in_ten_of_oracle" not in c else ("  ev ok" if c["ev_within_one_in_ten_of_oracle"] else "  EV WORSE")
        click.echo(f"{c['config']:>10}  {cells}{verdict}")
    if compare_path:
        for d in report["differences"]:
            click.echo(f"evplanner: differs: {d}", err=True)
        click.echo(f"{len(report['rows'])} flights compared with {compare_path}: {len(report['differences'])} differences", err=True)
        if report["differences"]:
            raise click.exceptions.Exit(1)


@cli.group()
def pgnn() -> None:
    """The physics-guided flight-time network: energy sweep, training, held-out evaluation."""


@pgnn.command("dataset")
@workers_option(2, "Sweep processes in parallel.")
@click.option("-o", "--output", default=None, help="Dataset file (default: recordings/pgnn/energy_sweep.json).")
@click.option("--replace-shipped", is_flag=True, help="Write over the shipped evplanner/pgnn/data/energy_sweep.json, which every flight reads.")
@force_option("an existing dataset file")
@click.option("--json", "as_json", is_flag=True, help="Print the per-depth fits as JSON.")
def pgnn_dataset(workers, output, replace_shipped, force, as_json):
    """Fly rest-to-rest minimum-jerk flights over depths 1..10 m x speeds 1..16 m/s; fit E(v) per depth."""
    from evplanner.pgnn import files
    from evplanner.experiments.energy_sweep import sweep
    from evplanner.pgnn.dataset import save

    path = files.destination(output, files.OUT_DATASET, files.DATASET, replace_shipped)
    check_output(path, force=force or replace_shipped)  # --replace-shipped is the request to write over it
    ds = sweep(workers=workers, progress=not as_json)
    save(ds, path)
    fits = [msgspec.structs.asdict(f) for f in ds.fits]
    if as_json:
        _emit_json({"dataset": str(path), "samples": len(ds.samples), "trackable": sum(s.trackable for s in ds.samples), "fits": fits})
        return
    for f in ds.fits:
        click.echo(f"{f.depth_m:4g} m: v* {f.v_star_m_s:5.2f} m/s ({'interior' if f.interior else 'boundary'}) E* {f.energy_at_v_star_j:6.1f} J, "
                   f"trackable {f.v_min_m_s:g}..{f.v_max_m_s:g} m/s, fit RMS {100 * f.rms_rel_error:.2f} %")
    click.echo(f"dataset: {path}")


@pgnn.command("train")
@click.option("--dataset", "dataset_path", default=None, help="Dataset file (default: the shipped one; a new sweep is in recordings/pgnn/energy_sweep.json).")
@click.option("--epochs", type=click.IntRange(1), default=2000, show_default=True)
@seed_option("Seed of the network's initial weights.")
@click.option("--lambda", "physics_lambda", type=float, default=1e-4, show_default=True, help="Physics weight (0: plain ANN).")
@click.option("-o", "--output", default=None, help="Model path without suffix (default: recordings/pgnn/pgnn, or recordings/pgnn/ann with --lambda 0).")
@click.option("--replace-shipped", is_flag=True, help="Write over the shipped model in evplanner/pgnn/data/ (pgnn or ann), which every flight uses.")
@force_option("an existing model (.npz, .json)")
@click.option("--json", "as_json", is_flag=True)
def pgnn_train(dataset_path, epochs, seed, physics_lambda, output, replace_shipped, force, as_json):
    """Train the PgNN (or, with --lambda 0, the plain ANN) on the dataset; writes .npz weights + .json config/metrics."""
    from evplanner.pgnn import files
    from evplanner.pgnn.dataset import load
    from evplanner.pgnn.model import TrainParams, train

    physics = physics_lambda > 0
    path = files.destination(output, files.OUT_PGNN if physics else files.OUT_ANN, files.PGNN if physics else files.ANN, replace_shipped)
    dataset = dataset_path or files.DATASET
    from evplanner.safepath import check_outputs

    check_outputs([path.with_suffix(".npz"), path.with_suffix(".json")], dataset, force=force or replace_shipped)
    ds = load(dataset)
    model = train(ds, TrainParams(epochs=epochs, seed=seed, physics_lambda=physics_lambda), progress=not as_json)
    model.save(path)
    info = msgspec.structs.asdict(model.info)
    if as_json:
        _emit_json({"model": str(path), **msgspec.to_builtins(model.info)})
        return
    click.echo(f"{info['kind']}: {epochs} epochs in {info['train_seconds']:.1f} s, loss {info['final_loss']:.4g} "
               f"(mse {info['final_mse']:.4g}, physics {info['final_physics']:.4g}); model: {path}.npz/.json")


@pgnn.command("eval")
@click.option("--dataset", "dataset_path", default=None)
@workers_option(2, "Sweep processes in parallel (the dense held-out sweep).")
@click.option("--sizes", default="3,5,10", show_default=True, help="Training-set sizes (depths) for the sample-efficiency curve.")
@click.option("--plot-dir", default="recordings/pgnn", show_default=True, help="Folder for the PNG plots.")
@click.option("--depths", default="1.5,2.5,3.5,4.5,5.5,6.5,7.5,8.5,9.5", show_default=True, help="Held-out depths (m).")
@click.option("--step", "step_m_s", type=float, default=0.1, show_default=True, help="Speed step of the dense sweep for the best flown energy (m/s).")
@click.option("--speeds", default="1:8", show_default=True, help="Speed range LO:HI of the dense sweep (m/s).")
@force_option("existing PNGs in --plot-dir")
@click.option("--json", "as_json", is_flag=True)
def pgnn_eval(dataset_path, workers, sizes, plot_dir, depths, step_m_s, speeds, force, as_json):
    """Energy regret on held-out depths (1.5..9.5 m) for PgNN, plain ANN and interpolation; sample efficiency.
    Exits 1 if the PgNN misses its regret bounds (mean <= 1 %, max <= 3 %)."""
    from evplanner.experiments.pgnn_report import evaluate

    try:
        ds_m = [float(x) for x in depths.split(",") if x.strip()]
        lo, hi = (float(x) for x in speeds.split(":"))
    except ValueError:
        raise click.UsageError(f"--depths {depths!r} / --speeds {speeds!r}: numbers, e.g. --depths 2.5,8.5 --speeds 1:8") from None
    from evplanner.experiments.pgnn_report import PLOTS
    from evplanner.safepath import check_outputs

    if plot_dir:
        check_outputs([os.path.join(plot_dir, name) for name in PLOTS], force=force)
    report = evaluate(dataset_path, workers, [int(x) for x in sizes.split(",") if x.strip()], plot_dir, progress=not as_json,
                      depths_m=ds_m, step_m_s=step_m_s, speeds_m_s=(lo, hi))
    if as_json:
        _emit_json(report)
        sys.exit(0 if report["bounds"]["pgnn"] else 1)
    for name in ("pgnn", "ann", "interp"):
        r = report[name]
        click.echo(f"{name:>6}: mean regret {100 * r['mean_regret']:.2f} %, max {100 * r['max_regret']:.2f} %, untrackable {r['untrackable']}")
    for n, r in report["sample_efficiency"].items():
        click.echo(f"trained on {n:>2} depths: " + ", ".join(f"{k} mean {100 * v['mean_regret']:.2f} % max {100 * v['max_regret']:.2f} %" for k, v in r.items()))
    click.echo(f"plots: {', '.join(report['plots'])}")
    b = report["bounds"]
    click.echo(f"regret bounds (mean <= {100 * b['max_mean_regret']:g} %, max <= {100 * b['max_regret']:g} %): "
               + ", ".join(f"{k} {'met' if b[k] else 'NOT met'}" for k in ("pgnn", "ann", "interp")))
    sys.exit(0 if b["pgnn"] else 1)


def _report(report: dict, as_json: bool) -> None:
    _emit_json(report) if as_json else click.echo(report["summary"])


@bench.command("physics")
@click.option("--repeats", type=int, default=5, show_default=True)
@click.option("--json", "as_json", is_flag=True)
def bench_physics(repeats, as_json):
    """Real-time factor of the physics-only closed loop, against a bare PyBullet stepping baseline."""
    from evplanner.bench import physics_benchmark

    _report(physics_benchmark(repeats), as_json)


@bench.command("render")
@click.option("--frames", type=int, default=40, show_default=True)
@click.option("--agreement", is_flag=True, help="Also compare the renderers on hovers at 2..6 m: box IoU, ring depth, event rate, EV IoU.")
@click.option("--json", "as_json", is_flag=True)
def bench_render(frames, agreement, as_json):
    """ms per frame of the ray caster and PyBullet's TinyRenderer at 320x240 and 640x480, same poses, same run, one core."""
    from evplanner.bench.render import render_benchmark, renderer_agreement

    out = render_benchmark(frames)
    if agreement:
        out["agreement"] = renderer_agreement()
        out["summary"] += "; " + out["agreement"]["summary"]
    _report(out, as_json)


@bench.command("tracking")
@click.option("--frames", type=int, default=60, show_default=True)
@click.option("--realtime-flights", type=click.IntRange(0), default=2, show_default=True, help="Realtime flights for the end-to-end latency (0: skip).")
@click.option("--json", "as_json", is_flag=True)
def bench_tracking(frames, realtime_flights, as_json):
    """Emulator vs render cost, SNN and depth-tracker cost (320x240, 640x480), live per-stage latency (as `bench latency`)."""
    from evplanner.bench import tracking_benchmark

    _report(tracking_benchmark(frames, realtime_flights), as_json)


@bench.command("latency")
@click.option("--flights", type=click.IntRange(1), default=3, show_default=True, help="Realtime flights per tracker.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None, help="Write the CDF plot (PNG) here.")
@click.option("--calibrate", is_flag=True, help="Write the live per-stage samples as a latency calibration (-o; one warm-up flight first).")
@click.option("-o", "--output", type=click.Path(dir_okay=False), default="latency-calibration.json", show_default=True,
              help="With --calibrate: the calibration file (the shipped one: evplanner/tracking/data/latency-calibration.json).")
@click.option("--ks", is_flag=True, help="Fly lockstep flights charged from the calibration; KS distance of their ages to the live ones.")
@click.option("--ks-plot", type=click.Path(dir_okay=False), default=None, help="With --ks: write the CDFs (PNG) here.")
@click.option("--calibration", default="", help="With --ks and no --calibrate: the calibration to charge from (default: the shipped one).")
@click.option("--lockstep-flights", type=click.IntRange(1), default=None, help="With --ks: lockstep flights per tracker (default: 5 x --flights).")
@force_option("an existing --plot, -o or --ks-plot file")
@click.option("--json", "as_json", is_flag=True)
@click.pass_context
def bench_latency(ctx, flights, plot_path, calibrate, output, ks, ks_plot, calibration, lockstep_flights, force, as_json):
    """EV vs Depth detection latency, live: per stage p50/p90/p99 (render, sensor, hops, queues, compute) and end to end."""
    import shlex
    import sys

    from evplanner.bench.calibrate import calibrate_and_check
    from evplanner.safepath import check_outputs

    needs(ctx, "output", calibrate, "--calibrate", flag="-o")
    for name in ("ks_plot", "lockstep_flights"):
        needs(ctx, name, ks, "--ks")
    needs(ctx, "calibration", ks and not calibrate, "--ks without --calibrate (which charges from the calibration it writes)")
    check_outputs([plot_path, output if calibrate else None, ks_plot], force=force)  # before the live flights

    command = "evplanner " + shlex.join(sys.argv[1:])
    _report(calibrate_and_check(flights, plot_path, output if calibrate else None, ks, ks_plot, calibration, lockstep_flights, command=command), as_json)


@bench.command("realtime", epilog=exit_codes_help(0, 2, 3, 4))
@click.option("--flights", type=click.IntRange(1), default=5, show_default=True, help="Realtime flights per tracker.")
@click.option("--record", "record", type=click.Path(dir_okay=False), default=None, help="Run the recorder too, into this MCAP file.")
@click.option("--rrd", type=click.Path(dir_okay=False), default=None, help="Run the Rerun viewer too, into this .rrd file.")
@click.option("--tracker", "trackers", type=click.Choice(["both", "ev", "depth"]), default="both", show_default=True, help="Which trackers fly (each --flights times).")
@force_option("an existing --record or --rrd file")
@click.option("--json", "as_json", is_flag=True)
def bench_realtime(flights, record, rrd, trackers, force, as_json):
    """Realtime EV and Depth flights on one pipeline of processes (default camera, both trackers, pgnn): rtf, late ticks, drops by stage,
    outcomes per flight. Exits 4 (after its report) if any flight fell behind, naming them."""
    from evplanner.bench.latency import realtime_benchmark
    from evplanner.safepath import check_outputs

    check_outputs({"--record": record, "--record's .part": record and record + ".part", "--rrd": rrd}, force=force)
    report = realtime_benchmark(flights, record, rrd, trackers=("ev", "depth") if trackers == "both" else (trackers,), force=force)
    _report(report, as_json)
    if report["behind_flights"]:
        raise FellBehind(f"{len(report['behind_flights'])} of {len(report['flights'])} realtime flights fell behind: {', '.join(report['behind_flights'])}")


@bench.command("pgnn")
@click.option("--count", type=int, default=1000, show_default=True, help="Queries to time.")
@click.option("--json", "as_json", is_flag=True)
def bench_pgnn(count, as_json):
    """Round trip of a speed query to the pgnn service (own process) vs the answer computed in-process."""
    from evplanner.bench import pgnn_benchmark

    _report(pgnn_benchmark(count), as_json)


@bench.command("best")
@click.option("--points", default="all", show_default=True, help="all (every energy start configuration), d4/y2 (run 1's), or one start point.")
@click.option("--perturbations", type=int, default=50, show_default=True, help="Seeded perturbations of the d4/y2 run 1 best flight to fly.")
@seed_option("Seed of the perturbations.")
@click.option("--out", "out_path", default=None, help="Also write the JSON here; points land in OUT.points.jsonl as they finish (a rerun resumes).")
@force_option("an existing --out that is not this benchmark's own resumable run")
@click.option("--json", "as_json", is_flag=True)
def bench_best(points, perturbations, seed, out_path, force, as_json):
    """The best known flight vs the old centre-crossing reference at the energy start points, and its perturbations flown."""
    from evplanner.experiments.best_bench import best_benchmark

    if out_path and not os.path.exists(out_path + ".points.jsonl"):  # like sweep -o: it resumes its own run, refuses another file
        check_output(out_path, force=force)

    report = best_benchmark(points, perturbations, seed, out=out_path, progress=not as_json)
    if out_path:
        from evplanner.safepath import atomic_output

        with atomic_output(out_path) as tmp:
            tmp.write_bytes(_JSON.encode(report))
    e = report["d4_y2_run1"]["energy_j"]
    report["summary"] = (f"best known flight at d4/y2 run 1: {'not flown' if e is None else f'{e:.1f} J flown'}; "
                         f"{len(report['start_points_all_at_or_below_old_figure'])} of {report['start_points']} start points at or below the old figure")
    _report(report, as_json)


@bench.command("bus")
@click.option("--count", type=int, default=1000, show_default=True, help="Messages per latency measurement.")
@click.option("--tls", "tls", is_flag=True,
              help="Only the TLS overhead: plain TCP vs TLS + user/password + access control, shared memory off, 3 interleaved rounds.")
@click.option("--json", "as_json", is_flag=True)
def bench_bus(count, tls, as_json):
    """Bus latency (runtime vs raw Zenoh, 1 KB and 600 KB), lockstep cost (threads vs procs), recorder rate; --tls: TLS vs plain."""
    from evplanner.bench.bus import bus_benchmark, tls_benchmark

    _report(tls_benchmark(count) if tls else bus_benchmark(count), as_json)


def main(argv: list[str] | None = None) -> int:
    """Entry point: errors become one line on stderr and a non-zero exit code, never a traceback."""
    try:
        rc = cli.main(args=argv, prog_name="evplanner", standalone_mode=False)
        if isinstance(rc, int):  # click hands back an Exit's code instead of raising it
            return rc
    except click.exceptions.Exit as e:
        return e.exit_code
    except click.exceptions.Abort:
        click.echo("evplanner: aborted", err=True)
        return 130
    except click.ClickException as e:
        click.echo(f"evplanner: error: {e.format_message()}", err=True)
        return e.exit_code
    except EvplannerError as e:
        click.echo(f"evplanner: error: {e}", err=True)
        return e.exit_code
    except KeyboardInterrupt:
        click.echo("evplanner: interrupted", err=True)
        return 130
    except Exception as e:  # a bug: still one line, with the traceback on request
        if os.environ.get("EVPLANNER_DEBUG"):
            raise
        click.echo(f"evplanner: internal error: {type(e).__name__}: {e} (set EVPLANNER_DEBUG=1 for the traceback)", err=True)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
