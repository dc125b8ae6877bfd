"""The ledger's crash-test hook: SIGKILL a process at an exact ledger write.

A :class:`~cellctl.ledger.database.WriteObserver` installed with
:func:`cellctl.ledger.database.observe_writes`.  It names each write by the
public :class:`~cellctl.ledger.Ledger` method that opened it (found in the
caller's frames, so production code passes nothing), numbers the writes of
the process (all ledgers counted together) and kills at the chosen one.

Environment (read by :func:`install_from_environment`):

``CELLCTL_LEDGER_KILL_AT="N:before" | "N:after"``
    SIGKILL at the N-th write (1-based): ``before`` = the statements ran,
    COMMIT not yet; ``after`` = right after COMMIT.
``CELLCTL_LEDGER_KILL_AT="METHOD[/STEP][#K]:before|after"``
    the same at the K-th (default 1st) write by that method (and step), e.g.
    ``begin_step/pick:before``, ``record_transition#3:after``: stable when the
    number of earlier writes varies (recognition iterations, transitions).
``CELLCTL_LEDGER_TRACE=PATH``
    append one JSON line per write, before its statements:
    ``{"n", "method", "step", "item", "pid"}``.

Method names are the public Ledger methods; ``session_start`` is the session
row that :meth:`Ledger.open` writes and ``migrate`` a schema migration.

A program runs under the hook as ``python -m tests.cellctl.ledger.kill_hook
-m MODULE ARGS...`` or ``... -c CODE ARGS...`` (from the repository root),
e.g. ``... -m cellctl daemon --config cell.yaml``; without either variable
the hook stays out.

>>> parse_kill_at("begin_step/pick#2:before")
KillAt(when='before', n=None, method='begin_step', step='pick', occurrence=2)
>>> parse_kill_at("3:during")
Traceback (most recent call last):
...
ValueError: CELLCTL_LEDGER_KILL_AT='3:during': expected N:before, N:after or METHOD[/STEP][#K]:before|after
"""

from __future__ import annotations

import json
import os
import runpy
import signal
import sys
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cellctl.ledger
from cellctl.ledger.database import observe_writes

KILL_AT_ENV = "CELLCTL_LEDGER_KILL_AT"
TRACE_ENV = "CELLCTL_LEDGER_TRACE"
#: Private Ledger methods that write, by the name the trace gives them.
PRIVATE_WRITERS = {"_start_session": "session_start", "migrate": "migrate"}
_LEDGER_PACKAGE = str(Path(cellctl.ledger.__file__).resolve().parent)
_FRAMEWORK = {"write", "_prepare", "begun", "_calling_point", "__enter__"}


@dataclass(frozen=True)
class KillAt:
    """Where to die: the ``n``-th write, or the ``occurrence``-th by ``method`` (and ``step``)."""

    when: str
    n: int | None = None
    method: str | None = None
    step: str | None = None
    occurrence: int = 1


def parse_kill_at(value: str) -> KillAt:
    """The value of ``CELLCTL_LEDGER_KILL_AT``; a malformed one is a one-line ValueError."""
    wrong = ValueError(f"{KILL_AT_ENV}={value!r}: expected N:before, N:after or METHOD[/STEP][#K]:before|after")
    where, _, when = value.strip().rpartition(":")
    if when not in ("before", "after") or not where:
        raise wrong
    if where.isdigit():
        if int(where) < 1:
            raise wrong
        return KillAt(when, n=int(where))
    name, _, occurrence = where.partition("#")
    method, _, step = name.partition("/")
    if not method.isidentifier() or not (occurrence or "1").isdigit() or int(occurrence or 1) < 1:
        raise wrong
    return KillAt(when, method=method, step=step or None, occurrence=int(occurrence or 1))


@dataclass(frozen=True)
class WritePoint:
    n: int
    method: str
    step: str | None
    item: str | None


class KillHook:
    """The write observer: traces every write and kills at :attr:`kill_at`."""

    def __init__(self, kill_at: KillAt | None = None, trace_path: str | None = None) -> None:
        self.kill_at = kill_at
        self.trace_path = trace_path
        self.count = 0
        self._seen: dict[tuple[str, str | None], int] = {}
        self._lock = threading.Lock()

    def begun(self) -> tuple[WritePoint, bool]:
        named = _calling_point()
        with self._lock:
            self.count += 1
            point = WritePoint(self.count, named.method, named.step, named.item)
            key = (point.method, point.step)
            self._seen[key] = self._seen.get(key, 0) + 1
            by_method = sum(v for (m, _), v in self._seen.items() if m == point.method)
        doomed = False
        target = self.kill_at
        if target is not None and target.n is not None:
            doomed = point.n == target.n
        elif target is not None:
            occurrence = self._seen[key] if target.step is not None else by_method
            doomed = (point.method == target.method and target.step in (None, point.step)
                      and occurrence == target.occurrence)
        if self.trace_path:
            line = json.dumps({"n": point.n, "method": point.method, "step": point.step, "item": point.item,
                               "pid": os.getpid()}) + "\n"
            descriptor = os.open(self.trace_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(descriptor, line.encode())  # one write(2) per line: whole lines even on SIGKILL
            finally:
                os.close(descriptor)
        return point, doomed

    def committing(self, token: tuple[WritePoint, bool]) -> None:
        self._maybe_die(token, "before")

    def committed(self, token: tuple[WritePoint, bool]) -> None:
        self._maybe_die(token, "after")

    def _maybe_die(self, token: tuple[WritePoint, bool], when: str) -> None:
        if token[1] and self.kill_at is not None and self.kill_at.when == when:
            os.kill(os.getpid(), signal.SIGKILL)


def _calling_point() -> WritePoint:
    """The Ledger method (and its step and item) whose write this is: the first
    frame in cellctl/ledger/ above the transaction's own."""
    frame = sys._getframe(1)
    while frame is not None:
        code = frame.f_code
        if (str(Path(code.co_filename).resolve().parent) == _LEDGER_PACKAGE
                and code.co_name not in _FRAMEWORK):
            local = frame.f_locals
            item, step = local.get("item_id"), local.get("step")
            return WritePoint(0, PRIVATE_WRITERS.get(code.co_name, code.co_name),
                              step if isinstance(step, str) else None, item if isinstance(item, str) else None)
        frame = frame.f_back
    return WritePoint(0, "unknown", None, None)


def install_from_environment(environ: Mapping[str, str] = os.environ) -> KillHook | None:
    """Install a :class:`KillHook` as the environment asks (None: it asks for none)."""
    kill_at, trace = environ.get(KILL_AT_ENV) or None, environ.get(TRACE_ENV) or None
    if kill_at is None and trace is None:
        return None
    hook = KillHook(parse_kill_at(kill_at) if kill_at else None, trace)
    observe_writes(hook)
    return hook


def main(argv: list[str]) -> None:
    """``-m MODULE ARGS...`` or ``-c CODE ARGS...``: run it as ``python`` would, under the hook."""
    if len(argv) < 2 or argv[0] not in ("-m", "-c"):
        raise SystemExit("usage: python -m tests.cellctl.ledger.kill_hook -m MODULE | -c CODE [ARGS...]")
    try:
        install_from_environment()
    except ValueError as err:
        raise SystemExit(f"kill_hook: {err}") from None
    if argv[0] == "-c":
        sys.argv = ["-c", *argv[2:]]
        exec(compile(argv[1], "<string>", "exec"), {"__name__": "__main__"})
        return
    sys.argv = [argv[1], *argv[2:]]
    runpy.run_module(argv[1], run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main(sys.argv[1:])
