"""The ``cellctl`` command line (typer + rich).

Each command group lives in its own module with a ``register(app)`` function,
listed in :data:`COMMAND_MODULES`.  :func:`main` turns every
:class:`~cellctl.errors.CellError` and every :class:`~drivers.errors.DriverError`
into one line on stderr and its exit code (the table in
:mod:`cellctl.cli.common`, shown under every command's ``--help``), never a
traceback; a usage error (a missing argument, an option out of range) is one
line too, exit code 2.
"""

from __future__ import annotations

import importlib
import sys

import typer

from cellctl.cli.common import EXIT_CODES_EPILOG, USAGE_EXIT_CODE, exit_code, usage_message
from cellctl.errors import KNOWN_ERRORS

app = typer.Typer(
    name="cellctl",
    help="Controller for a vision-guided pick-and-place robot cell.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

# Modules that add commands to ``app``; one line per command group.
COMMAND_MODULES: list[str] = [
    "cellctl.cli.config_cmd",
    "cellctl.cli.ops",
    "cellctl.cli.teach",
    "cellctl.cli.daemon_cmd",
    "cellctl.cli.streamer_cmd",
    "cellctl.cli.items",
    "cellctl.cli.kin",
    "cellctl.cli.sim",
    "cellctl.cli.vision",
    "cellctl.cli.calibrate",
    "cellctl.cli.demo",
    "cellctl.cli.plant",
    "cellctl.cli.hmi",
]

for _name in COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def command() -> "typer.core.TyperGroup":
    """The click command tree of ``app``, every command's help ending in the exit-code table."""
    import click

    root = typer.main.get_command(app)

    def mark(cmd: click.Command) -> None:
        cmd.epilog = EXIT_CODES_EPILOG
        for sub in getattr(cmd, "commands", {}).values():
            mark(sub)

    mark(root)
    return root


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``cellctl`` script."""
    from typer._click import exceptions as usage  # typer's click (the exceptions it raises)

    try:
        code = command().main(args=argv, prog_name="cellctl", standalone_mode=False)
    except usage.NoArgsIsHelpError as err:  # a group without its subcommand: its help
        if err.ctx is not None:
            print(err.ctx.get_help())
        sys.exit(USAGE_EXIT_CODE)
    except usage.ClickException as err:  # usage: one line, not rich's box
        where = err.ctx.command_path if getattr(err, "ctx", None) is not None else "cellctl"
        hint = f" (`{where} --help`)" if isinstance(err, usage.UsageError) else ""
        print(f"{where}: error: {usage_message(err)}{hint}", file=sys.stderr)
        sys.exit(USAGE_EXIT_CODE if isinstance(err, usage.UsageError) else err.exit_code)
    except typer.Abort:
        print("cellctl: interrupted", file=sys.stderr)
        sys.exit(130)
    except KNOWN_ERRORS as err:
        print(f"cellctl: error: {err}", file=sys.stderr)
        sys.exit(exit_code(err))
    except KeyboardInterrupt:
        print("cellctl: interrupted", file=sys.stderr)
        sys.exit(130)
    if isinstance(code, int) and code != 0:  # typer.Exit(code) or Ctrl-C (130)
        sys.exit(code)
