"""Running pipelines: up (the supervisor), ps, alive, compose, certs, soak."""

from __future__ import annotations

import os

import click

from evplanner.cli.options import check_output, emit_json, force_option, run_option
from evplanner.errors import ConfigError, EvplannerError
from evplanner.trackers import PERCEIVING


@click.command()
@click.option("-f", "--file", "compose_file", default=None, type=click.Path(exists=True, dir_okay=False),
              help="The compose file (default ./compose.yaml if there is one, else the dataflow table's: `evplanner compose` prints it).")
@run_option(help_text="Sets EVP_RUN for the processes (default: the file's default).")
@click.option("--logs", "log_dir", default=None, help="Folder for the per-process logs (default recordings/up-<time>/logs).")
@click.option("--quiet", is_flag=True, help="Do not echo the processes' output.")
def up(compose_file, run_id, log_dir, quiet):
    """Start the processes of a compose.yaml (process-compose schema) and supervise them until Ctrl-C.

    Without -f and without a ./compose.yaml it runs the dataflow table's compose, which needs no
    file at hand (an installed evplanner run from any folder).

    One supervisor per pipeline: while one runs, another on the same state file, run or router
    port refuses (exit 3) and leaves it alone. Ctrl-C, SIGTERM and SIGHUP (closing the terminal)
    stop every process; if this one is killed outright, its processes get SIGTERM from the kernel."""
    import time as _time
    from pathlib import Path

    from evplanner.errors import InfrastructureError
    from evplanner.runtime.supervisor import TABLE_COMPOSE, Supervisor, check_routers, claim_pipeline, load_compose

    if compose_file is None and Path("compose.yaml").is_file():
        compose_file = "compose.yaml"
    specs = load_compose(compose_file)
    if run_id:
        os.environ["EVP_RUN"] = run_id
    routers = check_routers(specs)
    with claim_pipeline(STATE_FILE, routers) as claim:  # refuses, in one line, while another runs this pipeline
        folder = Path(log_dir) if log_dir else Path("recordings") / f"up-{_time.strftime('%Y%m%d-%H%M%S')}" / "logs"
        sup = Supervisor(specs, folder, STATE_FILE, echo=not quiet, routers=routers)  # creates the folder of the logs
        if claim.stale is not None:
            click.echo(f"evplanner up: cleared the stale state of supervisor pid {claim.stale['supervisor_pid']} (not running)", err=True)
        click.echo(f"evplanner up: {len(specs)} processes from {compose_file or TABLE_COMPOSE}; logs in {folder}; state in {STATE_FILE}; Ctrl-C stops all", err=True)
        if sup.run():
            raise InfrastructureError(f"{sup.failure}; stopped everything")


STATE_FILE = os.environ.get("EVPLANNER_UP_STATE", "recordings/.up-state.json")


@click.command()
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
        emit_json(report)
        return
    click.echo(f"wrote a CA, the router's and {len(report['files']) - 2} services' certificates to {report['folder']} "
               f"(router reachable as {', '.join(report['router_hosts'])}; keys are 0600)")


@click.command()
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


@click.command()
@click.option("--state", "state_file", default=None, help="Supervisor state file (default recordings/.up-state.json).")
@click.option("--json", "as_json", is_flag=True, help="Per process: pid, state, ready, restarts, exit code, the supervisor's event times.")
def ps(state_file, as_json):
    """What `evplanner up` runs: each process, its pid, state, readiness and restarts.

    STATE is one of pending, running, restarting, exited, failed, stopped (see evplanner/runtime/supervisor.py);
    READY is yes only for a running process. A state file whose supervisor died without stopping its
    processes is "stale": only those whose pid still runs (the same process, by its start time) are running."""
    from evplanner.runtime.supervisor import read_state, state_lines

    state = read_state(state_file or STATE_FILE)
    if as_json:
        emit_json(state)
        return
    click.echo("\n".join(state_lines(state)))


@click.command(epilog="\b\nExit codes:\n  0  every flight succeeded as its single run does, no recording gaps\n  1  a flight failed, differed from its "
                    "earlier or in-process run, or a recording has gaps\n  2  usage error\n  3  the pipeline could not start or went away")
@click.option("--flights", type=click.IntRange(1), default=10, show_default=True, help="Lockstep flights back to back on one pipeline.")
@click.option("--tracker", type=click.Choice(PERCEIVING), default=PERCEIVING[0], show_default=True, help="Gate perception of every flight.")
@click.option("--connect", default=None, help="Fly on a running `evplanner up` through this router (default: start one of the dataflow table's compose, stop it after).")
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
        emit_json(report)
    else:
        click.echo(format_table(report))
    s = report["summary"]
    if s["successes"] < s["flights"] or s["mismatches"] or report["recording_gaps"]:
        raise click.exceptions.Exit(1)


@click.command()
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


COMMANDS = (up, ps, alive, compose, certs, soak)
