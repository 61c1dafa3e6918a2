"""Benchmarks (not tests): their figures go to docs/benchmarks.md."""

from __future__ import annotations

import os

import click

from evplanner.cli.options import JSON, check_output, echo_report, exit_codes_help, force_option, needs, seed_option
from evplanner.errors import FellBehind
from evplanner.trackers import PERCEIVING


@click.group()
def bench() -> None:
    """Benchmarks (not tests): figures go to docs/benchmarks.md."""


@bench.command("physics")
@click.option("--repeats", type=int, default=5, show_default=True)
@click.option("--json", "as_json", is_flag=True)
def bench_physics(repeats, as_json):
    """Real-time factor of the physics-only closed loop, against a bare PyBullet stepping baseline."""
    from evplanner.bench import physics_benchmark

    echo_report(physics_benchmark(repeats), as_json)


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
    echo_report(out, as_json)


@bench.command("tracking")
@click.option("--frames", type=int, default=60, show_default=True)
@click.option("--realtime-flights", type=click.IntRange(0), default=2, show_default=True, help="Realtime flights for the end-to-end latency (0: skip).")
@click.option("--json", "as_json", is_flag=True)
def bench_tracking(frames, realtime_flights, as_json):
    """Emulator vs render cost, SNN and depth-tracker cost (320x240, 640x480), live per-stage latency (as `bench latency`)."""
    from evplanner.bench import tracking_benchmark

    echo_report(tracking_benchmark(frames, realtime_flights), as_json)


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
    echo_report(calibrate_and_check(flights, plot_path, output if calibrate else None, ks, ks_plot, calibration, lockstep_flights, command=command), as_json)


@bench.command("realtime", epilog=exit_codes_help(0, 2, 3, 4))
@click.option("--flights", type=click.IntRange(1), default=5, show_default=True, help="Realtime flights per tracker.")
@click.option("--record", "record", type=click.Path(dir_okay=False), default=None, help="Run the recorder too, into this MCAP file.")
@click.option("--rrd", type=click.Path(dir_okay=False), default=None, help="Run the Rerun viewer too, into this .rrd file.")
@click.option("--tracker", "trackers", type=click.Choice(["all", *PERCEIVING]), default="all", show_default=True, help="Which trackers fly (each --flights times; all: every tracker row).")
@force_option("an existing --record or --rrd file")
@click.option("--json", "as_json", is_flag=True)
def bench_realtime(flights, record, rrd, trackers, force, as_json):
    """Realtime flights of each tracker on one pipeline of processes (default camera, every tracker running, pgnn): rtf, late ticks, drops by stage,
    outcomes per flight. Exits 4 (after its report) if any flight fell behind, naming them."""
    from evplanner.bench.latency import realtime_benchmark
    from evplanner.safepath import check_outputs

    check_outputs({"--record": record, "--record's .part": record and record + ".part", "--rrd": rrd}, force=force)
    report = realtime_benchmark(flights, record, rrd, trackers=PERCEIVING if trackers == "all" else (trackers,), force=force)
    echo_report(report, as_json)
    if report["behind_flights"]:
        raise FellBehind(f"{len(report['behind_flights'])} of {len(report['flights'])} realtime flights fell behind: {', '.join(report['behind_flights'])}")


@bench.command("pgnn")
@click.option("--count", type=int, default=1000, show_default=True, help="Queries to time.")
@click.option("--json", "as_json", is_flag=True)
def bench_pgnn(count, as_json):
    """Round trip of a speed query to the pgnn service (own process) vs the answer computed in-process."""
    from evplanner.bench import pgnn_benchmark

    echo_report(pgnn_benchmark(count), as_json)


@bench.command("best")
@click.option("--points", default="all", show_default=True, help="all (every energy start configuration), d4/y2 (run 1's), or one start point.")
@click.option("--perturbations", type=int, default=50, show_default=True, help="Seeded perturbations of the d4/y2 run 1 best flight to fly.")
@seed_option("Seed of the perturbations.")
@click.option("--out", "out_path", default=None, help="Also write the JSON here; points land in OUT.points.jsonl as they finish (a rerun resumes).")
@force_option("an existing --out that is not this benchmark's own resumable run")
@click.option("--json", "as_json", is_flag=True)
def bench_best(points, perturbations, seed, out_path, force, as_json):
    """The best known flight vs the centre-crossing reference at the energy start points, and its perturbations flown."""
    from evplanner.experiments.best_bench import best_benchmark, summary_line

    if out_path and not os.path.exists(out_path + ".points.jsonl"):  # like sweep -o: it resumes its own run, refuses another file
        check_output(out_path, force=force)

    report = best_benchmark(points, perturbations, seed, out=out_path, progress=not as_json)
    if out_path:
        from evplanner.safepath import atomic_output

        with atomic_output(out_path) as tmp:
            tmp.write_bytes(JSON.encode(report))
    report["summary"] = summary_line(report)  # after --out: the file holds the figures, not the line
    echo_report(report, as_json)


@bench.command("bus")
@click.option("--count", type=int, default=1000, show_default=True, help="Messages per latency measurement.")
@click.option("--tls", "tls", is_flag=True,
              help="Only the TLS overhead: plain TCP vs TLS + user/password + access control, shared memory off, 3 interleaved rounds.")
@click.option("--json", "as_json", is_flag=True)
def bench_bus(count, tls, as_json):
    """Bus latency (runtime vs raw Zenoh, 1 KB and 600 KB), lockstep cost (threads vs procs), recorder rate; --tls: TLS vs plain."""
    from evplanner.bench.bus import bus_benchmark, tls_benchmark

    echo_report(tls_benchmark(count) if tls else bus_benchmark(count), as_json)


COMMANDS = (bench,)
