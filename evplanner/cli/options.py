"""What the commands share: the JSON output, the option definitions every command spells one way,
the flight exit-code epilog, and the usage rules (an option needs its partner; the overwrite rule)."""

from __future__ import annotations

import click
import msgspec
import numpy as np

from evplanner.errors import EXIT_CODES, EvplannerError


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise NotImplementedError(f"cannot encode {type(obj).__name__} as JSON")


JSON = msgspec.json.Encoder(enc_hook=_json_default)
"""The one JSON encoder of the commands' output and the files they write (numpy values as plain numbers)."""


def emit_json(obj) -> None:
    """`--json`: one JSON document on stdout."""
    click.echo(JSON.encode(obj).decode())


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


def given(ctx: click.Context, name: str) -> bool:
    """True if option `name` was set on the command line (or its environment variable), not defaulted."""
    from click.core import ParameterSource

    return ctx.get_parameter_source(name) in (ParameterSource.COMMANDLINE, ParameterSource.ENVIRONMENT)


def needs(ctx: click.Context, name: str, partner_given: bool, partner: str, flag: str | None = None) -> None:
    """A usage error (exit 2) for option `name` (spelled `flag`) that would silently do nothing without its partner."""
    if given(ctx, name) and not partner_given:
        raise click.UsageError(f"{flag or '--' + name.replace('_', '-')} needs {partner}", ctx)


def check_output(output, *inputs, force: bool = False) -> None:
    """The overwrite rule (evplanner/safepath.py), imported only by the commands that write."""
    from evplanner.safepath import check_output as check

    check(output, *inputs, force=force)


def scenario_options(f):
    """The start configuration, shared by `fly` and `demo` (bounds: evplanner/scenario.py)."""
    from evplanner.scenario import DEPTH_RANGE_M, DRONE_Y_MARGIN_M, Scenario
    from evplanner.world.gate import GateParams

    lo, hi = DEPTH_RANGE_M
    L, start = GateParams().half_range_m, Scenario()  # the gate's half travel; the default start configuration
    for option in reversed((
        click.option("--depth", "depth_m", type=float, default=start.depth_m, show_default=True, help=f"Distance from the drone to the gate plane (m, {lo:g}..{hi:g})."),
        click.option("--drone-y", "drone_y_m", type=float, default=start.drone_y_m, show_default=True, help=f"Drone start Y (m, within +-{L + DRONE_Y_MARGIN_M:g})."),
        click.option("--gate-y", "gate_y_m", type=float, default=start.gate_y_m, show_default=True, help=f"Gate start Y (m), within +-L = +-{L:g} m (its travel)."),
        click.option("--gate-direction", type=GATE_DIRECTION, default=str(start.gate_direction), show_default=True, help="Gate start direction."),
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


def echo_report(report: dict, as_json: bool) -> None:
    """A benchmark's report: its JSON, or its own summary line."""
    emit_json(report) if as_json else click.echo(report["summary"])
