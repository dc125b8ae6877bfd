"""Validate a driver's configuration section with pydantic, one line per error.

>>> from pydantic import BaseModel, Field
>>> class Belt(BaseModel):
...     speed_mm_s: float = Field(gt=0)
>>> validate_config({"speed_mm_s": -1}, Belt, source="devices.yaml")
Traceback (most recent call last):
...
drivers.errors.DriverConfigError: devices.yaml: speed_mm_s: Input should be greater than 0 (got -1)
"""

from __future__ import annotations

from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from drivers.errors import DriverConfigError

M = TypeVar("M", bound=BaseModel)


def validate_config(data: Any, model: type[M], *, source: str) -> M:
    """``model`` from ``data``; the first pydantic error as ``source: key: message (got value)``."""
    try:
        return model.model_validate(data)
    except ValidationError as err:
        first = err.errors(include_url=False)[0]
        key = ".".join(str(part) for part in first["loc"] if not (isinstance(part, str) and "[" in part))
        message = first["msg"].removeprefix("Value error, ")
        got = "" if isinstance(first.get("input"), (dict, list)) else f" (got {first.get('input')!r:.60})"
        raise DriverConfigError(f"{source}: {key or '(top level)'}: {message}{got}") from err
