"""A running pipeline's streams (`topic list|echo|hz|pub`) and the messages' JSON Schemas."""

from __future__ import annotations

import click

from evplanner.cli.options import emit_json, force_option, needs
from evplanner.errors import EvplannerError


@click.group()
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
        emit_json(rows)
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
        emit_json(stats.as_dict())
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
        emit_json(sent.as_dict())
    else:
        who = "" if sent.matched else " (no subscriber matched it)"
        click.echo(f"published one {type(sent.msg).__name__} on {sent.key}{who}")


@click.command()
@click.option("--check", is_flag=True, help="Exit non-zero if schemas/ differs from the message Structs.")
@click.option("--out", "out_dir", default=None, help="Folder (default: ./schemas, the checked-in one when run from the root of a checkout).")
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


COMMANDS = (topic, schemas)
