"""The audit log: one JSON object per line for every accepted or refused
command, with the caller, written and ``fsync``'d before the reply goes out
(the cell PC may lose power; an operator action must not vanish from the record).

Bounded, so that no caller can fill the disk with it:

- **Refusals are rate-limited per uid**: a burst of :data:`REFUSAL_BURST`
  lines, then :data:`REFUSAL_RATE_PER_S` a second; the refusals beyond that
  are counted, and one ``"outcome": "suppressed"`` line per uid says how many
  (by code) when the burst is over (:meth:`AuditLog.flush_due`, at most
  :data:`SUMMARY_EVERY_S` after the first one suppressed) and at close.
  Accepted commands, and root's refusals (root may write anything anyway),
  are never suppressed.
- **Size-based rotation**: past :data:`ROTATE_BYTES` the file becomes
  ``audit.jsonl.1`` (``.1`` → ``.2`` …, :data:`KEEP_FILES` kept).
- An unparseable request keeps a printable prefix of :data:`MAX_RAW_CHARS`
  and its true size in ``bytes`` (the server counts an oversized line to its end).

A failed write raises :class:`AuditWriteError` and calls ``on_error`` (the
daemon's storage guard: no state-changing command without its record).

>>> import tempfile, json, pathlib
>>> path = pathlib.Path(tempfile.mkdtemp()) / "audit.jsonl"
>>> log = AuditLog(path)
>>> log.record(command={"cmd": "start"}, outcome="accepted", serial=1, uid=0, user="root", pid=42)
>>> log.close()
>>> entry = json.loads(path.read_text())
>>> entry["command"], entry["outcome"], entry["serial"], entry["user"]
({'cmd': 'start'}, 'accepted', 1, 'root')
"""

from __future__ import annotations

import datetime as dt
import json
import os
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from cellctl.errors import CellError, ConfigError

# Longest raw text kept from a refused, unparseable request.
MAX_RAW_CHARS = 200
# Refusals per uid: a burst, then a steady rate (token bucket).
REFUSAL_BURST = 20
REFUSAL_RATE_PER_S = 2.0
SUMMARY_EVERY_S = 10.0
# Size-based rotation (hand-written: logging.handlers.RotatingFileHandler
# swallows write errors and does not fsync, and this log must do both).
ROTATE_BYTES = 10 * 1024 * 1024
KEEP_FILES = 5
#: The most bytes :meth:`AuditLog.tail` reads from the end of the file.
TAIL_BYTES = 512 * 1024


class AuditWriteError(CellError):
    """The audit log could not be written (disk full, I/O error)."""

    exit_code = 1


@dataclass
class _Bucket:
    tokens: float = float(REFUSAL_BURST)
    stamp: float = field(default_factory=time.monotonic)
    suppressed: Counter = field(default_factory=Counter)
    since: str = ""
    first_suppressed: float = 0.0
    user: str = ""


class AuditLog:
    """Append-only, fsync'd, rotated JSON-lines file (mode 0640)."""

    def __init__(self, path: str | Path, *, rotate_bytes: int = ROTATE_BYTES, keep: int = KEEP_FILES,
                 refusal_burst: int = REFUSAL_BURST, refusal_rate_per_s: float = REFUSAL_RATE_PER_S) -> None:
        self.path = Path(path)
        self.rotate_bytes = rotate_bytes
        self.keep = keep
        self.refusal_burst = refusal_burst
        self.refusal_rate_per_s = refusal_rate_per_s
        #: ``on_error(what, err)`` after a failed write (the storage guard).
        self.on_error: Callable[[str, OSError], None] | None = None
        self.failures = 0
        self._lock = threading.Lock()
        self._buckets: dict[int, _Bucket] = {}
        self._fd = -1
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._open()
        except OSError as err:
            raise ConfigError(f"audit log {self.path}: cannot open: {err.strerror}") from err

    def _open(self) -> None:
        self._fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC, 0o640)
        self._size = os.fstat(self._fd).st_size

    def record(
        self,
        *,
        command: Any,
        outcome: str,
        uid: int,
        user: str,
        pid: int,
        serial: int | None = None,
        reason: str | None = None,
        code: str | None = None,
        size: int | None = None,
    ) -> None:
        """Write one entry (raises :class:`AuditWriteError`).  A refusal over its
        uid's rate is counted instead (see the module docstring).  ``size``: the
        true length of an unparseable request of which ``command`` is a prefix."""
        if outcome == "refused" and uid != 0 and not self._admit_refusal(uid, user, code or outcome):
            return
        if isinstance(command, (bytes, bytearray)):
            # Unparseable input: keep a bounded, printable prefix only.
            command = {"raw": bytes(command[:MAX_RAW_CHARS]).decode("utf-8", "backslashreplace"),
                       "bytes": len(command) if size is None else size}
        entry: dict[str, Any] = {
            "time": _now(),
            "uid": uid,
            "user": user,
            "pid": pid,
            "command": command,
            "serial": serial,
            "outcome": outcome,
        }
        if code:
            entry["code"] = code  # why refused: invalid, too_large, denied, refused, error, internal, unavailable
        if reason:
            entry["reason"] = reason
        self._write(entry)

    def flush_due(self, *, force: bool = False) -> None:
        """Write the summary of each uid whose suppressed refusals are due."""
        now = time.monotonic()
        due = []
        with self._lock:
            for uid, bucket in self._buckets.items():
                if bucket.suppressed and (force or now - bucket.first_suppressed >= SUMMARY_EVERY_S):
                    due.append((uid, bucket.user, bucket.since, dict(bucket.suppressed)))
                    bucket.suppressed.clear()
        for uid, user, since, codes in due:
            self._write({"time": _now(), "uid": uid, "user": user, "pid": None,
                         "command": {"summary": "refusals over the rate limit"}, "serial": None,
                         "outcome": "suppressed", "count": sum(codes.values()), "codes": codes, "since": since})

    def _admit_refusal(self, uid: int, user: str, code: str) -> bool:
        now = time.monotonic()
        with self._lock:
            bucket = self._buckets.setdefault(uid, _Bucket(tokens=float(self.refusal_burst), stamp=now))
            bucket.tokens = min(float(self.refusal_burst),
                                bucket.tokens + (now - bucket.stamp) * self.refusal_rate_per_s)
            bucket.stamp = now
            if bucket.tokens >= 1.0:
                bucket.tokens -= 1.0
                return True
            if not bucket.suppressed:
                bucket.since, bucket.first_suppressed, bucket.user = _now(), now, user
            bucket.suppressed[code] += 1
            return False

    def _write(self, entry: dict[str, Any]) -> None:
        line = (json.dumps(entry, separators=(",", ":"), default=str) + "\n").encode("utf-8")
        with self._lock:
            try:
                if self._fd < 0:
                    self._open()  # after a failed rotation
                if self._size and self._size + len(line) > self.rotate_bytes:
                    self._rotate()
                view = memoryview(line)
                while view:  # os.write may write less than asked
                    view = view[os.write(self._fd, view):]
                os.fsync(self._fd)
                self._size += len(line)
            except OSError as err:
                self.failures += 1
                failed = err
            else:
                return
        if self.on_error is not None:
            self.on_error(f"audit log {self.path}", failed)
        raise AuditWriteError(f"audit log {self.path}: cannot write: {failed.strerror or failed}") from failed

    def _rotate(self) -> None:
        """``audit.jsonl`` → ``.1`` → ``.2`` … (the oldest beyond ``keep`` removed)."""
        os.close(self._fd)
        self._fd = -1
        for number in range(self.keep - 1, 0, -1):
            older = self.path.with_name(f"{self.path.name}.{number}")
            if older.exists():
                os.replace(older, self.path.with_name(f"{self.path.name}.{number + 1}"))
        os.replace(self.path, self.path.with_name(f"{self.path.name}.1"))
        self._open()

    def tail(self, limit: int) -> list[dict[str, Any]]:
        """The last ``limit`` entries of the current file (not the rotated ones), oldest first;
        at most :data:`TAIL_BYTES` are read from its end (a line cut there is left out)."""
        try:
            with open(self.path, "rb") as handle:
                size = handle.seek(0, os.SEEK_END)
                handle.seek(max(0, size - TAIL_BYTES))
                data = handle.read(TAIL_BYTES)
        except OSError:
            return []
        lines = data.split(b"\n")
        if size > TAIL_BYTES:
            lines = lines[1:]  # the first line may begin before the part read
        entries = []
        for line in lines[-(limit + 1):]:
            try:
                entry = json.loads(line)
            except ValueError:
                continue
            if isinstance(entry, dict):
                entries.append(entry)
        return entries[-limit:] if limit > 0 else []

    def close(self) -> None:
        try:
            self.flush_due(force=True)
        except AuditWriteError:
            pass  # already reported through on_error
        with self._lock:
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1


def _now() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="milliseconds")
