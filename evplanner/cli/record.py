"""Recordings: record, replay, info, view, export, convert, recover."""

from __future__ import annotations

import click

from evplanner.cli.options import check_output, emit_json, force_option, given, needs, run_option
from evplanner.errors import ConfigError, EvplannerError


@click.command()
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

    if record_frames and given(ctx, "frame_rate_hz"):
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


@click.command()
@click.argument("path", type=click.Path(exists=True, dir_okay=False))
@click.option("--json", "as_json", is_flag=True)
def info(path, as_json):
    """Streams, schemas, message counts, duration and metadata of a recording (like `ros2 bag info`)."""
    from evplanner.io.recording import decoded_metadata, info_lines
    from evplanner.io.recording import info as mcap_info

    report = mcap_info(path)
    if as_json:
        emit_json(decoded_metadata(report))
        return
    click.echo("\n".join(info_lines(report)))


@click.command()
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
    from evplanner.runtime.through import replay_through, summary_lines

    if through:
        if run_id or skip or only or start_s or loops != 1:
            raise ConfigError("--through replays the whole recording on its own router: no --run, --skip, --only, --start or --loop")
        if out:
            check_output(out, mcap_path, force=force)
        report = replay_through(mcap_path, list(through), out, rate, progress=not as_json, force=force)
        for warning in report["warnings"]:
            click.echo(f"evplanner: warning: {warning}", err=True)
        if as_json:
            emit_json(report)
            return
        click.echo("\n".join(summary_lines(report)))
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
        emit_json(report)
        return
    click.echo(f"replayed {report['messages']} messages on {len(report['streams'])} streams under evp/{run_id}/")


@click.command()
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


@click.command()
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
        emit_json(r)
        return
    click.echo(f"exported {r['messages']} messages on {len(r['channels'])} channels into {r['output']} (from {r['source_messages']}: "
               f"{r['bad']} bad, {sum(r['unused'].values())} with nothing to show)" + ("" if r["complete"] else "  (source INCOMPLETE: run evplanner recover)"))


@click.command()
@click.argument("broken", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help="The complete MCAP file to write.")
@force_option()
def recover(broken, output, force):
    """Salvage a recording whose writer was killed: every complete chunk goes into a new, complete file."""
    from evplanner.io.recording import recover as mcap_recover

    check_output(output, broken, force=force)
    r = mcap_recover(broken, output)
    click.echo(f"recovered {r['messages']} messages into {r['path']}")


@click.command()
@click.argument("mcap_path", type=click.Path(exists=True, dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False), help=".rrd file to write")
@force_option()
def convert(mcap_path, output, force):
    """Convert an MCAP recording to a Rerun .rrd file (Rerun cannot decode our msgpack channels)."""
    from evplanner.io.viewer import mcap_to_rrd

    check_output(output, mcap_path, force=force)
    n = mcap_to_rrd(mcap_path, output)
    click.echo(f"converted {n} messages into {output}")


COMMANDS = (record, info, view, replay, export, convert, recover)
