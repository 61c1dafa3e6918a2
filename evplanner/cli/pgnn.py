"""The physics-guided flight-time network: its dataset (energy sweep), training and evaluation."""

from __future__ import annotations

import os
import sys

import click
import msgspec

from evplanner.cli.options import check_output, emit_json, force_option, seed_option, workers_option


@click.group()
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
    from evplanner.experiments.energy_sweep import sweep
    from evplanner.pgnn import files
    from evplanner.pgnn.dataset import fit_lines, save

    path = files.destination(output, files.OUT_DATASET, files.DATASET, replace_shipped)
    check_output(path, force=force or replace_shipped)  # --replace-shipped is the request to write over it
    ds = sweep(workers=workers, progress=not as_json)
    save(ds, path)
    fits = [msgspec.structs.asdict(f) for f in ds.fits]
    if as_json:
        emit_json({"dataset": str(path), "samples": len(ds.samples), "trackable": sum(s.trackable for s in ds.samples), "fits": fits})
        return
    click.echo("\n".join([*fit_lines(ds), f"dataset: {path}"]))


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
        emit_json({"model": str(path), **msgspec.to_builtins(model.info)})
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
    from evplanner.experiments.pgnn_report import evaluate, summary_lines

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
        emit_json(report)
        sys.exit(0 if report["bounds"]["pgnn"] else 1)
    click.echo("\n".join(summary_lines(report)))
    sys.exit(0 if report["bounds"]["pgnn"] else 1)


COMMANDS = (pgnn,)
