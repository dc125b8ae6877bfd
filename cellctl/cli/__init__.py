"""The ``cellctl`` command line (typer + rich).

Each command group lives in its own module with a ``register(app)`` function,
listed in :data:`COMMAND_MODULES`.  :func:`main` turns every
:class:`~cellctl.errors.CellError` and every :class:`~drivers.errors.DriverError`
into one line on stderr and its exit code (the table in
:mod:`cellctl.cli.common`), never a traceback.
"""

from __future__ import annotations

import importlib
import sys

import typer

from cellctl.cli.common import exit_code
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
    "cellctl.cli.daemon_cmd",
    "cellctl.cli.items",
    "cellctl.cli.kin",
    "cellctl.cli.sim",
    "cellctl.cli.vision",
    "cellctl.cli.calibrate",
    "cellctl.cli.demo",
    "cellctl.cli.plant",
]

for _name in COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``cellctl`` script."""
    try:
        app(args=argv, prog_name="cellctl")
    except KNOWN_ERRORS as err:
        print(f"cellctl: error: {err}", file=sys.stderr)
        sys.exit(exit_code(err))
    except KeyboardInterrupt:
        print("cellctl: interrupted", file=sys.stderr)
        sys.exit(130)
