"""The evaluation harnesses: the paper's table of oracle flights, `eval best|tracking|closed-loop`."""

from __future__ import annotations

import click

from evplanner.cli.options import GATE_DIRECTION, JSON, VELOCITY_MODEL, check_output, emit_json, force_option, needs, seed_option, workers_option
from evplanner.config import TRACKERS
from evplanner.errors import EvplannerError
from evplanner.planner.params import PlannerParams
from evplanner.scenario import Scenario

START = Scenario()
"""The default start configuration (the scenario's own defaults)."""
CRUISE_SPEED_M_S = PlannerParams().cruise_speed_m_s


@click.command()
@click.option("--gate-speed", "gate_speed_m_s", type=float, default=START.gate_speed_m_s, show_default=True)
@click.option("--cruise-speed", "cruise_speed_m_s", type=float, default=CRUISE_SPEED_M_S, show_default=True)
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None, help="Write a PNG of energies per configuration.")
@force_option("an existing --plot file")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object with every flight.")
def table(gate_speed_m_s, cruise_speed_m_s, plot_path, force, as_json):
    """Oracle flights over every start configuration of the paper's success-rate table."""
    from evplanner.experiments.flights import run_table, table_lines

    if plot_path:
        check_output(plot_path, force=force)
    report = run_table(gate_speed_m_s, cruise_speed_m_s, plot_path, progress=not as_json)
    if as_json:
        emit_json(report)
        return
    click.echo("\n".join(table_lines(report)))


@click.group("eval")
def eval_group() -> None:
    """Evaluation harnesses."""


@eval_group.command("best")
@click.option("--depth", "depth_m", type=float, default=START.depth_m, show_default=True, help="Distance to the gate plane (m).")
@click.option("--drone-y", "drone_y_m", type=float, default=START.drone_y_m, show_default=True, help="Drone start Y (m).")
@click.option("--gate-y", "gate_y_m", type=float, default=START.gate_y_m, show_default=True, help="Gate start Y (m).")
@click.option("--gate-direction", type=GATE_DIRECTION, default=str(START.gate_direction), show_default=True, help="Gate start direction.")
@click.option("--gate-speed", "gate_speed_m_s", type=float, default=START.gate_speed_m_s, show_default=True, help="Gate speed (m/s).")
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
        emit_json(report)
    elif not report["success"]:
        raise EvplannerError("no optimum of any bounce-free segment flew this start configuration through the gate")
    else:
        click.echo(f"best known flight: {report['energy_j']:.1f} J flown, {report['model_energy_j']:.1f} J in the model "
                   f"(crossing {report['crossing_offset_m']:.2f} m off-centre at {report['t_cross_s']:.2f} s; not a bound)")


def _depths(text: str) -> tuple[float, ...]:
    """`--depths`: start depths of the paper's range (2..6 m)."""
    try:
        out = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise click.BadParameter(f"{text!r} is not a comma-separated list of numbers", param_hint="--depths") from None
    if not out or any(not 2.0 <= d <= 6.0 for d in out):
        raise click.BadParameter(f"{text!r}: each depth must be in 2..6 m", param_hint="--depths")
    return out


@eval_group.command("tracking")
@click.option("--seconds", type=float, default=1.5, show_default=True, help="Hover time per depth.")  # TRACKING_HOVER_S (its module imports torch)
@seed_option("Seed of the sensors' noise and the backdrop.")
@click.option("--plot", "plot_path", default="recordings/tracking_iou.png", show_default=True, help="PNG of IoU vs depth.")
@force_option("an existing --plot file")
@click.option("--in-flight", "in_flight", is_flag=True,
              help="Approach flights from 2..6 m with whole-flight perception instead of hovers: IoU over the frames with the ring in full view, EV with and without ego-motion compensation (no plot).")
@click.option("--depths", default="2,3,4,5,6", show_default=True, help="With --in-flight: comma-separated start depths (m), each in 2..6.")
@click.option("--json", "as_json", is_flag=True)
def eval_tracking(seconds, seed, plot_path, force, in_flight, depths, as_json):
    """Hover at 2..6 m while the ring moves; EV (events + SNN) and depth trackers vs the ground-truth box."""
    from pathlib import Path

    needs(click.get_current_context(), "depths", in_flight, "--in-flight (the hover's depths are fixed: 2..6 m)")
    if in_flight:
        from evplanner.experiments.inflight import evaluate_in_flight, summary_lines as inflight_lines

        report = evaluate_in_flight(_depths(depths), seed=seed, progress=not as_json)
        if as_json:
            emit_json(report)
        else:
            click.echo("\n".join(inflight_lines(report)))
        return
    if plot_path:
        check_output(plot_path, force=force)  # before torch is imported: a refusal takes no time
    from evplanner.experiments.plots import plot_tracking
    from evplanner.tracking.evaluate import evaluate_tracking, summary_lines

    report = evaluate_tracking(seconds=seconds, seed=seed, progress=not as_json)
    if plot_path:
        Path(plot_path).parent.mkdir(parents=True, exist_ok=True)
        plot_tracking(report, plot_path)
    if as_json:
        emit_json(report)
        return
    click.echo("\n".join(summary_lines(report) + ([f"plot: {plot_path}"] if plot_path else [])))


@eval_group.command("closed-loop")
@click.option("--seeds", type=click.IntRange(1), default=1, show_default=True, help="Seeds per flight of the table (66 flights each).")
@click.option("--trackers", default="oracle,ev,depth", show_default=True, help="Comma-separated trackers to fly.")
@workers_option(1, "Pipelines in parallel (one process each).")
@click.option("--velocity-model", type=VELOCITY_MODEL, default="fixed", show_default=True,
              help=f"What sets t_traj. Defaults to fixed ({CRUISE_SPEED_M_S:g} m/s), unlike `fly` (pgnn), so the trackers are compared on one speed and the table does not move when the network is retrained.")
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

    from evplanner.config import FlightConfig
    from evplanner.experiments.closed_loop import run_closed_loop, table_lines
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
            tmp.write_bytes(JSON.encode(report))
    if plot_path:
        Path(plot_path).parent.mkdir(parents=True, exist_ok=True)
        plot_closed_loop(report, plot_path)
    if as_json:
        emit_json(report)
    elif report["configurations"]:
        click.echo("\n".join(table_lines(report, names)))
    if compare_path:
        for d in report["differences"]:
            click.echo(f"evplanner: differs: {d}", err=True)
        click.echo(f"{len(report['rows'])} flights compared with {compare_path}: {len(report['differences'])} differences", err=True)
        if report["differences"]:
            raise click.exceptions.Exit(1)


COMMANDS = (table, eval_group)
