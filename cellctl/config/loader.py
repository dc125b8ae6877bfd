"""Load YAML into pydantic models with one-line, key-naming errors.

>>> from pydantic import BaseModel
>>> class Belt(BaseModel):
...     speed_mm_s: float
>>> from cellctl.config.loader import model_from_data
>>> model_from_data({"speed_mm_s": "fast"}, Belt, source="belt.yaml")
Traceback (most recent call last):
...
cellctl.errors.ConfigError: belt.yaml: speed_mm_s: Input should be a valid number, unable to parse string as a number (got 'fast')
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from cellctl.errors import ConfigError
from cellctl.filelimits import MAX_CONFIG_BYTES, read_bounded

M = TypeVar("M", bound=BaseModel)


def _key_path(loc: tuple) -> str:
    parts: list[str] = []
    for item in loc:
        if isinstance(item, int):
            parts.append(f"[{item}]")
        else:
            text = str(item)
            # A key with a line break would split the one-line error: such a key is shown as its repr.
            parts.append(("." if parts else "") + (text if text.isprintable() else repr(text)))
    return "".join(parts) or "(top level)"


def _model_at(model: type[BaseModel] | None, loc: tuple) -> type[BaseModel] | None:
    """The pydantic model class that holds the last key of ``loc``."""
    import typing

    current: Any = model
    for part in loc[:-1]:
        if isinstance(part, int) or current is None:
            continue
        if isinstance(current, type) and issubclass(current, BaseModel):
            field = current.model_fields.get(part)
            if field is None:
                return None
            current = field.annotation
        # Unwrap Optional[...], list[...], dict[str, ...] down to a model class.
        for _ in range(4):
            args = [a for a in typing.get_args(current) if a is not type(None)]
            if isinstance(current, type) and issubclass(current, BaseModel) or not args:
                break
            current = args[-1]
    return current if isinstance(current, type) and issubclass(current, BaseModel) else None


def format_validation_error(err: ValidationError, source: str, model: type[BaseModel] | None = None) -> str:
    """The first error of ``err`` as ``source: key.path: message (got …)``.

    An unknown key names the keys that are allowed there.
    """
    first = err.errors(include_url=False)[0]
    # Drop pydantic's internal tags (function-after[...], union members).
    loc = tuple(p for p in first["loc"] if not (isinstance(p, str) and "[" in p))
    message = first["msg"]
    if first["type"] == "extra_forbidden":
        holder = _model_at(model, loc)
        if holder is not None:
            allowed = ", ".join(sorted(holder.model_fields))
            return f"{source}: {_key_path(loc)}: unknown key; allowed keys here: {allowed}"
    if message.startswith("Value error, "):
        message = message[len("Value error, ") :]
    got = first.get("input")
    suffix = ""
    if first["type"] not in ("missing",) and not isinstance(got, (dict, list)):
        text = repr(got)
        suffix = f" (got {text if len(text) <= 60 else text[:57] + '...'})"
    return f"{source}: {_key_path(loc)}: {message}{suffix}"


def load_yaml(path: str | Path) -> Any:
    """Read a YAML file; every failure becomes a ConfigError naming the file."""
    path = Path(path)
    data = read_bounded(path, MAX_CONFIG_BYTES, error=ConfigError)  # /dev/zero, a 2 GB file: refused
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ConfigError(f"{path}: cannot read: {err}") from err
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as err:
        mark = getattr(err, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        problem = getattr(err, "problem", None) or str(err).splitlines()[0]
        raise ConfigError(f"{path}: not valid YAML{where}: {problem}") from err
    except (ValueError, TypeError, RecursionError) as err:
        # PyYAML's constructors raise these past YAMLError: a timestamp like
        # 2001-13-45 or ``!!int x`` (ValueError), nesting ~1000 deep (RecursionError).
        raise ConfigError(f"{path}: not valid YAML: {type(err).__name__}: {str(err)[:80]}") from err


def model_from_data(data: Any, model: type[M], *, source: str) -> M:
    """Validate already-parsed data against ``model``."""
    if data is None:
        raise ConfigError(f"{source}: file is empty")
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source, model)) from err


def load_model(path: str | Path, model: type[M]) -> M:
    """Load ``path`` as YAML and validate it as ``model``."""
    return model_from_data(load_yaml(path), model, source=str(path))
