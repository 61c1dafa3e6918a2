"""The `evplanner` command line. Every command has --help; scripts use --json.

The root group is here; each command group is a module of this package, loaded when one of its
commands is asked for (`COMMAND_MODULES`)."""

from __future__ import annotations

import importlib
import os

import click

from evplanner.errors import EvplannerError


SECTIONS = {
    "Start here": ("demo", "fly"),
    "Pipelines": ("up", "ps", "alive", "topic", "compose", "certs", "soak"),
    "Recordings": ("record", "info", "view", "replay", "retrack", "compare", "convert", "export", "recover"),
    "Experiments": ("sweep", "report", "table", "eval", "pgnn", "energy"),
    "Benchmarks": ("bench",),
}
"""The top-level help's groups of commands, in order; a command in none of them is listed under Other."""


COMMAND_MODULES = {
    "fly": "flight", "demo": "flight", "energy": "flight",
    "up": "pipeline", "ps": "pipeline", "alive": "pipeline", "compose": "pipeline", "certs": "pipeline", "soak": "pipeline",
    "record": "record", "info": "record", "view": "record", "replay": "record", "export": "record", "convert": "record", "recover": "record",
    "topic": "topic", "schemas": "topic",
    "sweep": "experiments", "report": "experiments", "compare": "experiments", "retrack": "experiments",
    "table": "evaluation", "eval": "evaluation",
    "pgnn": "pgnn",
    "bench": "bench",
}
"""Each top-level command and the module of this package that defines it (in its COMMANDS). A
command's module is imported when the command is asked for, so `evplanner alive` (the readiness
probe, run every second per service while a pipeline starts) loads the bus and not the simulator."""


class _SectionedGroup(click.Group):
    """A group whose commands load on demand (`COMMAND_MODULES`), whose help lists them by
    `SECTIONS`, starting with where to start, and whose commands end on Ctrl-C with one line
    and exit 130."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(COMMAND_MODULES)

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name not in COMMAND_MODULES:
            return None
        module = importlib.import_module(f"evplanner.cli.{COMMAND_MODULES[name]}")
        return next(c for c in module.COMMANDS if c.name == name)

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

