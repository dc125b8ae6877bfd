"""Helpers shared by the CLI modules: argument parsing and output."""

from __future__ import annotations

import json
import math
import sys
from typing import Any

import typer
from rich.console import Console

from cellctl.errors import KNOWN_ERRORS, CellError, DriverConfigError, InvalidArgumentError

# Human output goes to stderr when --json is given, so stdout stays parseable.
console = Console(highlight=False)
err_console = Console(stderr=True, highlight=False)


# The exit codes of both error trees (``cellctl.errors`` and ``drivers.errors``):
#   0  done
#   1  refused or not completed: a supervisor refusal, a motion or driver failure
#   2  bad input: configuration, an argument, a file (ConfigError, InputError,
#      DriverConfigError, InvalidArgumentError)
#   3  no daemon on the socket; 4 access denied (cellctl.daemon.client)
# A CellError carries its code (``exit_code``); a driver error is mapped here.
DRIVER_EXIT_CODES: dict[type[Exception], int] = {DriverConfigError: 2, InvalidArgumentError: 2}


def exit_code(err: BaseException) -> int:
    """The exit code of an error from either tree (1 for any other driver error).

    >>> from cellctl.errors import ConfigError, DriverTimeoutError
    >>> exit_code(ConfigError("x")), exit_code(InvalidArgumentError("x")), exit_code(DriverTimeoutError("x"))
    (2, 2, 1)
    """
    if isinstance(err, CellError):
        return err.exit_code
    if isinstance(err, KNOWN_ERRORS):
        return next((code for cls, code in DRIVER_EXIT_CODES.items() if isinstance(err, cls)), 1)
    return 1


def parse_floats(text: str, count: int | None, name: str) -> list[float]:
    """Parse ``"1,-2.5,3"``; a wrong count or a non-number is a usage error.

    >>> parse_floats("-300,0,500", 3, "--xyz")
    [-300.0, 0.0, 500.0]
    >>> parse_floats("1,x", 2, "--xyz")
    Traceback (most recent call last):
    ...
    typer._click.exceptions.BadParameter: --xyz: 'x' is not a number
    """
    parts = [p.strip() for p in text.split(",")]
    values: list[float] = []
    for part in parts:
        try:
            value = float(part)
        except ValueError:
            raise typer.BadParameter(f"{name}: {part!r} is not a number") from None
        if not math.isfinite(value):
            raise typer.BadParameter(f"{name}: {part!r} is not a finite number")
        values.append(value)
    if count is not None and len(values) != count:
        raise typer.BadParameter(f"{name}: expected {count} comma-separated numbers, got {len(values)}")
    return values


def emit_json(obj: Any) -> None:
    """Write one JSON object on its own line of stdout and flush it."""
    sys.stdout.write(json.dumps(obj, separators=(",", ":"), default=_jsonable) + "\n")
    sys.stdout.flush()


def _jsonable(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")
