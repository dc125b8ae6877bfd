"""structlog set-up: JSON lines when stdout is not a terminal (journald, CI),
coloured console output when it is.

The drivers log through stdlib :mod:`logging` (``drivers.*`` loggers, fields in
each record's ``extra``); :func:`configure` gives the root logger one handler
whose :class:`structlog.stdlib.ProcessorFormatter` renders those records with
the same processors and renderer as cellctl's own events, on the same stream,
with the fields as keys and ``component`` naming the logger.
"""

from __future__ import annotations

import logging
import sys

import structlog

_configured = False

# Loggers whose records (INFO and up, as configured) the daemon's log shows;
# other libraries' loggers keep stdlib's default (WARNING and up).
STDLIB_LOGGERS = ("drivers",)


class _CurrentStream(logging.StreamHandler):
    """A handler writing to the stream given, or to whatever ``sys.stderr`` is at
    each record (pytest and the CLI swap it), like logging's last-resort handler."""

    def __init__(self, stream=None) -> None:
        super().__init__(stream)
        self._fixed = stream

    @property
    def stream(self):
        return self._fixed if self._fixed is not None else sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass  # set by StreamHandler.__init__; the property decides


def _component(_logger, _name, event_dict):
    """A stdlib record's logger name as ``component`` (what cellctl's events carry)."""
    record = event_dict.get("_record")
    if record is not None:
        event_dict.setdefault("component", record.name)
    return event_dict


def configure(level: str = "info", *, json: bool | None = None, stream=None) -> None:
    """Configure structlog, and stdlib logging for the drivers, once for the process.

    ``json=None`` picks JSON when the stream is not a TTY.  Logs go to stderr by
    default so that ``--json`` results on stdout stay machine-readable.
    """
    global _configured
    target = stream or sys.stderr
    if json is None:
        json = not target.isatty()
    renderer = (
        structlog.processors.JSONRenderer()
        if json
        else structlog.dev.ConsoleRenderer(colors=target.isatty())
    )
    shared = [
        structlog.contextvars.merge_contextvars,
        structlog.processors.add_log_level,
        structlog.processors.TimeStamper(fmt="iso", utc=True),
    ]
    numeric_level = logging.getLevelNamesMapping()[level.upper()]
    structlog.configure(
        processors=[*shared, structlog.processors.format_exc_info, renderer],
        wrapper_class=structlog.make_filtering_bound_logger(numeric_level),
        logger_factory=structlog.PrintLoggerFactory(file=target),
        cache_logger_on_first_use=False,
    )
    _configure_stdlib(numeric_level, renderer, shared, stream)
    _configured = True


def _configure_stdlib(level: int, renderer, shared, stream) -> None:
    handler = _CurrentStream(stream)
    handler.set_name("cellctl")
    handler.setFormatter(structlog.stdlib.ProcessorFormatter(
        foreign_pre_chain=[*shared, structlog.stdlib.ExtraAdder(), _component],
        processors=[structlog.stdlib.ProcessorFormatter.remove_processors_meta,
                    structlog.processors.format_exc_info, renderer],
    ))
    root = logging.getLogger()
    for old in [h for h in root.handlers if h.get_name() == "cellctl"]:
        root.removeHandler(old)
    root.addHandler(handler)
    for name in STDLIB_LOGGERS:
        logging.getLogger(name).setLevel(level)


def get_logger(name: str, **context):
    """A bound structlog logger carrying ``component=name``."""
    if not _configured:
        configure("warning")
    # A lazy proxy, not .bind(): a module-level logger made at import time must
    # follow a later configure() (the daemon's JSON on stdout, its level).
    return structlog.get_logger(component=name, **context)
