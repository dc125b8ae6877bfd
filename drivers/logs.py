"""Logging of the drivers: stdlib :mod:`logging`, one logger per module.

Drivers log events with fields, ``log.warning("modbus_failed", request=what,
error=str(err))``; the fields travel in the record's ``extra`` so that any
stdlib set-up renders them (the application's structlog formatter shows them
as keys; a plain ``logging.basicConfig`` shows the event name).  Nothing here
configures handlers: that is the application's job.
"""

from __future__ import annotations

import logging
from collections.abc import MutableMapping
from typing import Any

# Keyword arguments that stdlib logging itself takes; every other one is a field.
_LOGGING_KEYWORDS = frozenset({"exc_info", "stack_info", "stacklevel", "extra"})


class EventLogger(logging.LoggerAdapter):
    """A stdlib logger whose calls take fields as keywords (``context`` on every record).

    >>> import logging
    >>> log = get_logger("drivers.example", device="conveyor")
    >>> log.process("conveyor_stop", {"reason": "operator"})
    ('conveyor_stop', {'extra': {'device': 'conveyor', 'reason': 'operator'}})
    """

    def process(self, msg: Any, kwargs: MutableMapping[str, Any]) -> tuple[Any, MutableMapping[str, Any]]:
        fields = {key: kwargs.pop(key) for key in list(kwargs) if key not in _LOGGING_KEYWORDS}
        kwargs["extra"] = {**(self.extra or {}), **kwargs.get("extra", {}), **fields}
        return msg, kwargs


def get_logger(module: str, **context: Any) -> EventLogger:
    """``logging.getLogger(module)`` taking fields; pass ``__name__``."""
    return EventLogger(logging.getLogger(module), context)
