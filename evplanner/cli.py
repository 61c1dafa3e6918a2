"""The `evplanner` command line. Every command has --help; scripts use --json."""

from __future__ import annotations

import os
import sys

import click
import msgspec
import numpy as np

from evplanner.errors import EvplannerError


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise NotImplementedError(f"cannot encode {type(obj).__name__} as JSON")


_JSON = msgspec.json.Encoder(enc_hook=_json_default)


def _emit_json(obj) -> None:
    click.echo(_JSON.encode(obj).decode())


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="evplanner")
def cli() -> None:
    """Fly a simulated Parrot Bebop 2 through a moving ring gate with near-minimum energy."""


@cli.command()
@click.option("--depth", "depth_m", type=float, default=4.0, show_default=True, help="Distance from the drone to the gate plane (m).")
@click.option("--drone-y", "drone_y_m", type=float, default=0.0, show_default=True, help="Drone start Y (m).")
@click.option("--gate-y", "gate_y_m", type=float, default=2.0, show_default=True, help="Gate start Y (m), within +-L.")
@click.option("--gate-speed", "gate_speed_m_s", type=float, default=0.8, show_default=True, help="Gate speed v_r (m/s).")
@click.option("--gate-direction", type=click.IntRange(-1, 1), default=-1, show_default=True, help="Gate start direction, +1 or -1.")
@click.option("--tracker", default="oracle", show_default=True, help="Gate perception: oracle (ground truth).")
@click.option("--cruise-speed", "cruise_speed_m_s", type=float, default=3.0, show_default=True, help="Speed that sets t_traj = depth / speed.")
@click.option("--energy-set", default="public_code", show_default=True, help="Motor energy parameter set (public_code, paper_table).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of every random source of the run.")
@click.option("--plot", "plot_path", type=click.Path(dir_okay=False), default=None, help="Write a PNG of the flight here.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of a summary.")
def fly(depth_m, drone_y_m, gate_y_m, gate_speed_m_s, gate_direction, tracker, cruise_speed_m_s, energy_set, seed, plot_path, as_json):
    """Hover, perceive the gate, plan and fly through it; print the outcome."""
    from evplanner.experiments import flight_config, run_flight

    if gate_direction == 0:
        raise EvplannerError("--gate-direction must be +1 or -1")
    config = flight_config(depth_m, drone_y_m, gate_y_m, gate_speed_m_s, gate_direction, tracker, cruise_speed_m_s, energy_set, seed)
    result = run_flight(config, plot_path)
    if as_json:
        _emit_json(result)
        return
    verdict = "SUCCESS" if result.success else "FAILURE"
    click.echo(
        f"{verdict}: crossed inside={result.crossed_inside} collided={result.collided} "
        f"energy={result.energy_j:.1f} J (hover {result.hover_energy_j:.1f} J) "
        f"flight={result.flight_time_s:.2f} s hover={result.hover_time_s:.2f} s "
        f"t_traj={result.t_traj_s:.2f} s{' (lengthened)' if result.t_traj_lengthened else ''} "
        f"clearance={result.min_clearance_m:.3f} m"
    )
    if plot_path:
        click.echo(f"plot: {plot_path}")


@cli.group()
def energy() -> None:
    """The brushless-DC motor energy model."""


@energy.command("hover")
@click.option("--set", "set_name", default="public_code", show_default=True, help="Parameter set (public_code, paper_table).")
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
def energy_hover(set_name, as_json):
    """Power drawn by the four motors while the Bebop 2 hovers."""
    from evplanner.energy import hover_power_w
    from evplanner.experiments import energy_set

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
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object with every flight.")
def table(gate_speed_m_s, cruise_speed_m_s, plot_path, as_json):
    """Oracle flights over every start configuration of the paper's success-rate table."""
    from evplanner.experiments import run_table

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


@cli.group()
def bench() -> None:
    """Benchmarks (not tests): figures go to docs/benchmarks.md."""


@bench.command("physics")
@click.option("--repeats", type=int, default=5, show_default=True)
@click.option("--json", "as_json", is_flag=True)
def bench_physics(repeats, as_json):
    """Real-time factor of the physics-only closed loop, against a bare PyBullet stepping baseline."""
    from evplanner.bench import physics_benchmark

    report = physics_benchmark(repeats)
    _emit_json(report) if as_json else click.echo(report["summary"])


@bench.command("render")
@click.option("--frames", type=int, default=40, show_default=True)
@click.option("--json", "as_json", is_flag=True)
def bench_render(frames, as_json):
    """Milliseconds per rendered frame at 320x240 and 640x480, and a 60 Hz rendering flight's real-time factor."""
    from evplanner.bench import render_benchmark

    report = render_benchmark(frames)
    _emit_json(report) if as_json else click.echo(report["summary"])


def main(argv: list[str] | None = None) -> int:
    """Entry point: errors become one line on stderr and a non-zero exit code, never a traceback."""
    try:
        cli.main(args=argv, prog_name="evplanner", standalone_mode=False)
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
        return 2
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
