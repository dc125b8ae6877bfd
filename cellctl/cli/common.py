"""Helpers shared by the CLI modules: argument parsing and output."""

from __future__ import annotations

import json
import math
import sys
from collections.abc import Iterable
from typing import Any

import typer
from rich.console import Console

from cellctl.errors import KNOWN_ERRORS, CellError, DriverConfigError, InputError, InvalidArgumentError

# Human output goes to stderr when --json is given, so stdout stays parseable.
console = Console(highlight=False)
err_console = Console(stderr=True, highlight=False)


# The one exit-code table of every command, for both error trees (``cellctl.errors`` and
# ``drivers.errors``).  A CellError carries its code (``exit_code``): InputError and
# ConfigError 2, DaemonUnavailableError 3, AccessDeniedError 4 (cellctl.daemon.client), the
# rest 1; a driver error is mapped in DRIVER_EXIT_CODES; a usage error of the command line
# (a missing argument, an option out of range) is 2.  README.md and ``--help`` show this table.
EXIT_CODES: dict[int, str] = {
    0: "done (the command reached its end: the target state, the motion finished)",
    1: "refused or failed (the cell refused it, a motion, device or command did not complete)",
    2: "bad input (an argument, option, configuration or file)",
    3: "no daemon (nothing answers on the control socket)",
    4: "permission denied (the caller's group may not do this)",
}
EXIT_CODES_EPILOG = "Exit codes: " + " · ".join(f"{code} {text.split(' (')[0]}" for code, text in EXIT_CODES.items()) + "."
USAGE_EXIT_CODE = 2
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


def folding_table(title: str, columns: Iterable[str], *, justify: str = "left") -> Any:
    """A rich table whose every column folds (wraps) at any width: a long id, state or
    box is never cut with "…" (a pipe or a log gets 80 columns).  Rich is imported here,
    on use, as the CLI modules do."""
    from rich.table import Table

    table = Table(title=title)
    for column in columns:
        table.add_column(column, overflow="fold", justify=justify)
    return table


def write_image(path, image) -> None:
    """``image`` into ``path`` (the format from its extension); InputError (exit 2) naming the path."""
    import cv2

    try:
        ok = cv2.imwrite(str(path), image)
    except cv2.error as err:
        raise InputError(f"{path}: cannot write image ({err.msg.strip() if hasattr(err, 'msg') else err})") from err
    if not ok:
        raise InputError(f"{path}: cannot write image (unknown extension or folder missing)")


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


# Pydantic's words for the bounds of an option (typer checks ``min=``/``max=`` with pydantic).
_BOUND_WORDS = {"less_than_equal": ("at most", "le"), "less_than": ("below", "lt"),
                "greater_than_equal": ("at least", "ge"), "greater_than": ("above", "gt")}


def usage_message(err: Exception) -> str:
    """One line for a command-line usage error; a bound in the project's words.

    >>> from pydantic import Field, TypeAdapter, ValidationError
    >>> from typing import Annotated
    >>> try:
    ...     TypeAdapter(Annotated[float, Field(le=30)]).validate_python(45.0)
    ... except ValidationError as cause:
    ...     bad = typer.BadParameter("Input should be less than or equal to 30", param_hint="'STEP_DEG'")
    ...     bad.__cause__ = cause
    >>> usage_message(bad)
    "'STEP_DEG' must be at most 30, got 45.0"
    """
    from pydantic import ValidationError

    cause = err.__cause__
    if isinstance(err, typer.BadParameter) and isinstance(cause, ValidationError):
        first = cause.errors(include_url=False)[0]
        words = _BOUND_WORDS.get(first["type"])
        hint = err.param_hint or (err.param.get_error_hint() if err.param is not None else "the value")
        if isinstance(hint, (list, tuple)):
            hint = " / ".join(hint)
        if words is not None:
            bound = first.get("ctx", {}).get(words[1])
            bound = f"{bound:g}" if isinstance(bound, (int, float)) else bound
            return f"{hint} must be {words[0]} {bound}, got {first.get('input')}"
        return f"{hint}: {first['msg'].lower()}, got {first.get('input')!r}"
    format_message = getattr(err, "format_message", None)
    return format_message() if callable(format_message) else str(err)
