"""Experiments and their results: sweep, report, compare (EV vs Depth), retrack."""

from __future__ import annotations

import sys

import click

from evplanner.cli.options import check_output, emit_json, force_option, needs, workers_option
from evplanner.errors import EvplannerError


@click.command()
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
        emit_json(report)
    else:
        click.echo(f"{report['experiment']}: {report['successes']}/{report['flights']} succeeded ({report['flown_now']} flown now, "
                   f"{report['wall_time_s']:.0f} s); table: {report['csv']}, {report['parquet']}")


@click.command()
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
        from evplanner.experiments.check import check, mismatch_lines, summary_line

        rep = check(results, check_n, progress=not as_json)
        if as_json:
            emit_json(rep)
        for line in mismatch_lines(rep):
            click.echo(f"evplanner: mismatch: {line}", err=True)
        if not as_json:
            click.echo(summary_line(rep))
        sys.exit(1 if rep["mismatches"] else 0)
    out = out or str(default_output(results))
    check_outputs([out, Path(out).with_suffix(""), readme], force=force)  # before any figure is drawn
    summary = write_report(results, out)
    if readme:
        update_readme(readme, Path(out).read_text())
    if as_json:
        emit_json(summary)
    else:
        click.echo(f"{summary['report']}: {len(summary['experiments'])} experiments, {summary['flights']} flights, {len(summary['figures'])} figures")


@click.command()
@click.argument("recordings", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", "out_dir", type=click.Path(file_okay=False), default=None, help="Folder for compare.md and the PNGs (default REC.compare/).")
@force_option("an existing compare.md and its PNGs")
@click.option("--json", "as_json", is_flag=True)
def compare(recordings, out_dir, force, as_json):
    """EV vs Depth from recordings: latency (p50/p90/p99, CDF), detection rate, IoU and lateral error, perception time, energy."""
    from pathlib import Path

    from evplanner.experiments.compare import OUTPUTS, compare as run
    from evplanner.safepath import check_outputs

    folder = Path(out_dir) if out_dir else Path(recordings[0]).with_suffix(".compare")  # compare's own default
    for inp in recordings:
        check_output(folder, inp, force=True)
    check_outputs([folder / name for name in OUTPUTS], *recordings, force=force)  # the table and both plots

    report = run(list(recordings), out_dir)
    if as_json:
        emit_json(report)
        return
    with open(report["table"]) as f:
        click.echo(f.read(), nl=False)
    click.echo(f"table: {report['table']}; plots: {', '.join(report['figures'])}")


@click.command()
@click.argument("mcap_path", type=click.Path(exists=True, dir_okay=False))
@click.option("--json", "as_json", is_flag=True)
def retrack(mcap_path, as_json):
    """Replay a recording's events and depth frames through both trackers; score them against its ground truth."""
    from evplanner.experiments.retrack import retrack as run
    from evplanner.experiments.retrack import summary_lines

    report = run(mcap_path)
    if not report["flights"]:
        raise EvplannerError(f"{mcap_path}: no flight with sensor data (record a perception flight: fly --tracker ev --record)")
    if not report["complete"]:  # what was read is scored and printed; the exit code says it was not all (a truncated file reads as 2 elsewhere)
        for warning in report["warnings"]:
            click.echo(f"evplanner: warning: {warning}", err=True)
    if as_json:
        emit_json(report)
        if not report["complete"]:
            sys.exit(2)
        return
    click.echo("\n".join(summary_lines(report)))
    if not report["complete"]:
        sys.exit(2)


COMMANDS = (sweep, report, compare, retrack)
