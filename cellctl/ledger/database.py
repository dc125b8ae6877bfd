"""The ledger's SQLite file: identity, the one-writer lock, migrations, write transactions.

Durability
----------
``journal_mode=WAL`` and ``synchronous=FULL``: :meth:`LedgerFile.write` runs
its statements in one ``BEGIN IMMEDIATE ... COMMIT`` and returns only after
the commit reached the disk.

Refusing what is not a ledger
-----------------------------
A file that is not a ledger (corrupt, foreign, from a newer cellctl) is
refused with a :class:`LedgerError` (an InputError: exit code 2) and is never
written: the SQLite header, ``PRAGMA application_id``, ``user_version`` and
``quick_check`` are read before the journal mode is set
(:mod:`cellctl.ledger.schema`).

One writer
----------
A read-write open takes an exclusive ``flock`` on ``PATH.lock``, released by
the kernel even on SIGKILL, and writes its pid there for the next one's error
message.  Read-only opens (``cellctl items``) take no lock.

Observing writes
----------------
:func:`observe_writes` installs one process-wide :class:`WriteObserver` that is
told when each write transaction has begun, is about to commit and has
committed.  Production installs none; the crash tests use it to SIGKILL a
controller at an exact write (tests/cellctl/ledger/kill_hook.py).

>>> import tempfile, pathlib
>>> folder = tempfile.TemporaryDirectory()
>>> book = LedgerFile.open(pathlib.Path(folder.name) / "ledger.sqlite3", stamp=lambda: "2026-01-01T00:00:00.000Z")
>>> book.schema_version == schema.SCHEMA_VERSION, book.journal_mode, book.synchronous
(True, 'wal', 2)
>>> LedgerFile.open(pathlib.Path(folder.name) / "ledger.sqlite3", stamp=str)  # doctest: +ELLIPSIS
Traceback (most recent call last):
...
cellctl.ledger.database.LedgerError: ... ledger in use by pid ...
>>> book.close(); folder.cleanup()
"""

from __future__ import annotations

import fcntl
import functools
import os
import sqlite3
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any, Protocol

from cellctl.errors import InputError
from cellctl.ledger import schema
from cellctl.logs import get_logger

log = get_logger("ledger")

_SQLITE_MAGIC = b"SQLite format 3\x00"


class LedgerError(InputError):
    """The ledger file is unusable (corrupt, foreign, newer, missing, in use)."""

    def __init__(self, message: str) -> None:
        # One line: SQLite's texts may carry the schema's SQL or a multi-line report.
        super().__init__(" ".join(str(message).split()))


def damage_is_ledger_error(*also: type[Exception]):
    """Decorate a reading method of an object with a ``path``: damaged records met
    after ``quick_check`` passed (bad UTF-8, an index that disagrees with its
    table, a changed schema) raise a :class:`LedgerError`, not sqlite3's or
    Python's own exceptions.  ``also``: further exception types that mean damage there."""

    def decorate(method):
        @functools.wraps(method)
        def wrapper(self, *args, **kwargs):
            try:
                return method(self, *args, **kwargs)
            except (sqlite3.DatabaseError, IndexError, UnicodeDecodeError, *also) as err:
                raise LedgerError(f"{self.path}: ledger is corrupt ({type(err).__name__}: {err})") from err

        return wrapper

    return decorate


class WriteObserver(Protocol):
    """Told of every write transaction of every read-write ledger of the process,
    in the writing thread, while the ledger's lock is held."""

    def begun(self) -> object:
        """After ``BEGIN IMMEDIATE``, before the statements; the result is passed on."""

    def committing(self, token: object) -> None:
        """The statements ran; ``COMMIT`` comes next."""

    def committed(self, token: object) -> None:
        """Right after ``COMMIT``."""


_observer: WriteObserver | None = None


def observe_writes(observer: WriteObserver | None) -> WriteObserver | None:
    """Install ``observer`` (``None`` removes it); returns the one it replaces."""
    global _observer
    previous, _observer = _observer, observer
    return previous


class LedgerFile:
    """One open ledger file: its connection, its lock and its write transactions.

    Thread safety: one connection guarded by :attr:`lock` (re-entrant); hold
    it for every read of :attr:`connection`.
    """

    def __init__(self, connection: sqlite3.Connection, path: Path, *, readonly: bool,
                 lock_handle: IO[str] | None) -> None:
        self.connection = connection
        self.path = path
        self.readonly = readonly
        self.lock = threading.RLock()
        self._lock_handle = lock_handle

    @classmethod
    def open(cls, path: Path, *, readonly: bool = False, create: bool = True,
             stamp: Callable[[], str]) -> "LedgerFile":
        """Open (or create) the file, check that it is a ledger and, read-write,
        bring its schema to :data:`~cellctl.ledger.schema.SCHEMA_VERSION`.

        ``stamp`` gives the ISO time written into a new file's ``meta``.
        """
        path = Path(path)
        exists = path.exists()
        if not exists and (readonly or not create):
            raise LedgerError(f"{path}: no ledger there")
        if exists:
            _check_header(path)
        elif not path.parent.exists():
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as err:
                raise LedgerError(f"{path.parent}: cannot create the ledger folder: {err.strerror or err}") from err
        lock_handle = None if readonly else _take_lock(path)
        try:
            connection = _connect(path, readonly=readonly)
        except BaseException:
            _release_lock(lock_handle)
            raise
        file = cls(connection, path, readonly=readonly, lock_handle=lock_handle)
        try:
            file._prepare(stamp)
        except (sqlite3.DatabaseError, UnicodeDecodeError, IndexError) as err:
            # A damaged schema text may not even decode.
            file.close()
            raise LedgerError(f"{path}: not a readable ledger (corrupt database: {type(err).__name__}: {err})") from err
        except BaseException:
            file.close()
            raise
        return file

    def _prepare(self, stamp: Callable[[], str]) -> None:
        db = self.connection
        try:
            application_id = db.execute("PRAGMA application_id").fetchone()[0]
            version = db.execute("PRAGMA user_version").fetchone()[0]
            tables = db.execute("SELECT count(*) FROM sqlite_master").fetchone()[0]
        except sqlite3.DatabaseError as err:
            raise LedgerError(f"{self.path}: not a readable ledger (corrupt database: {err})") from err
        fresh = application_id == 0 and version == 0 and tables == 0
        if fresh and self.readonly:
            raise LedgerError(f"{self.path}: empty database, not a ledger yet")
        if not fresh and application_id != schema.APPLICATION_ID:
            raise LedgerError(
                f"{self.path}: not a cellctl ledger (an SQLite database of another application, "
                f"application_id {application_id:#010x}); refusing to touch it"
            )
        if version < 0:  # user_version is a signed 32-bit field: only a damaged header holds -N
            raise LedgerError(f"{self.path}: ledger is corrupt (schema version {version}); it was not modified")
        if version > schema.SCHEMA_VERSION:
            raise LedgerError(
                f"{self.path}: ledger schema v{version} is newer than this cellctl knows "
                f"(v{schema.SCHEMA_VERSION}); upgrade cellctl"
            )
        if not fresh:
            problem = self.quick_check()
            if problem != "ok":
                raise LedgerError(f"{self.path}: ledger is corrupt ({problem}); it was not modified")
        if self.readonly:
            if version < schema.SCHEMA_VERSION:
                raise LedgerError(
                    f"{self.path}: ledger schema v{version} is older than v{schema.SCHEMA_VERSION}; "
                    "start the controller once to migrate it"
                )
            return
        try:
            mode = db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            db.execute("PRAGMA synchronous=FULL")
            db.execute("PRAGMA foreign_keys=ON")
        except sqlite3.DatabaseError as err:
            raise LedgerError(f"{self.path}: cannot set up the ledger: {err}") from err
        if mode.lower() != "wal":
            raise LedgerError(f"{self.path}: the file system refused WAL mode (got {mode!r})")
        self.migrate(version, stamp)

    def migrate(self, version: int, stamp: Callable[[], str]) -> None:
        """Take the file from schema ``version`` to the current one, one
        transaction per migration (with its version bump)."""
        for index in range(version, schema.SCHEMA_VERSION):
            with self.write() as cur:
                if index == 0:
                    cur.execute(f"PRAGMA application_id={schema.APPLICATION_ID}")
                for statement in _statements(schema.MIGRATIONS[index]):
                    cur.execute(statement)
                if index == 0:
                    cur.execute("INSERT INTO meta(key, value) VALUES ('created_at', ?)", (stamp(),))
                cur.execute(f"PRAGMA user_version={index + 1}")
            log.info("ledger_migrated", path=str(self.path), to_version=index + 1)

    @contextmanager
    def write(self) -> Iterator[sqlite3.Cursor]:
        """One write transaction: committed when the block ends, rolled back when it raises."""
        if self.readonly:
            raise LedgerError(f"{self.path}: opened read-only")
        with self.lock:
            cur = self.connection.cursor()
            try:
                cur.execute("BEGIN IMMEDIATE")
                observer = _observer
                token = observer.begun() if observer is not None else None
                try:
                    yield cur
                except BaseException:
                    cur.execute("ROLLBACK")
                    raise
                if observer is not None:
                    observer.committing(token)
                cur.execute("COMMIT")
                if observer is not None:
                    observer.committed(token)
            except sqlite3.DatabaseError as err:
                raise LedgerError(f"{self.path}: ledger write failed: {err}") from err
            finally:
                cur.close()

    # -- facts about the file ----------------------------------------------------

    def quick_check(self) -> str:
        """``"ok"``, or the first problems ``PRAGMA quick_check`` reports, on one line."""
        try:
            with self.lock:
                rows = self.connection.execute("PRAGMA quick_check").fetchall()
        except sqlite3.DatabaseError as err:
            return str(err)
        # SQLite's report spans lines ("*** in database main ***\nPage 3: ..."); the error is one line.
        return "ok" if rows == [("ok",)] else "; ".join(" ".join(str(r[0]).split()) for r in rows[:3])

    def integrity_check(self) -> str:
        with self.lock:
            rows = self.connection.execute("PRAGMA integrity_check").fetchall()
        return "ok" if rows == [("ok",)] else "; ".join(str(r[0]) for r in rows)

    @property
    def schema_version(self) -> int:
        with self.lock:
            return self.connection.execute("PRAGMA user_version").fetchone()[0]

    @property
    def journal_mode(self) -> str:
        with self.lock:
            return self.connection.execute("PRAGMA journal_mode").fetchone()[0]

    @property
    def synchronous(self) -> int:
        """2 is FULL."""
        with self.lock:
            return self.connection.execute("PRAGMA synchronous").fetchone()[0]

    def close(self) -> None:
        with self.lock:
            try:
                self.connection.close()
            finally:
                _release_lock(self._lock_handle)
                self._lock_handle = None


def _statements(script: str) -> list[str]:
    """The statements of ``script``; a ``;`` inside a trigger's BEGIN ... END does not end one."""
    statements, current = [], ""
    for part in script.split(";"):
        current += part + ";"
        if sqlite3.complete_statement(current):
            if current.strip(" \n;"):
                statements.append(current.strip())
            current = ""
    return statements


def _check_header(path: Path) -> None:
    try:
        with open(path, "rb") as handle:
            head = handle.read(len(_SQLITE_MAGIC))
    except OSError as err:
        raise LedgerError(f"{path}: cannot read: {err.strerror or err}") from err
    if head and head != _SQLITE_MAGIC:
        raise LedgerError(f"{path}: not an SQLite database (corrupt or foreign file); it was not modified")


def _connect(path: Path, *, readonly: bool) -> sqlite3.Connection:
    uri = f"{path.resolve().as_uri()}?mode={'ro' if readonly else 'rwc'}"
    try:
        connection = sqlite3.connect(uri, uri=True, isolation_level=None, check_same_thread=False, timeout=5.0)
    except sqlite3.Error as err:
        raise LedgerError(f"{path}: cannot open the ledger: {err}") from err
    connection.row_factory = sqlite3.Row
    return connection


def _take_lock(path: Path) -> IO[str]:
    lock_path = path.with_name(path.name + ".lock")
    try:
        handle = open(lock_path, "a+")
    except OSError as err:
        raise LedgerError(f"{lock_path}: cannot create the lock file: {err.strerror or err}") from err
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError as err:
        handle.seek(0)
        holder = handle.read().strip() or "another process"
        handle.close()
        raise LedgerError(f"{path}: ledger in use by {holder}") from err
    handle.seek(0)
    handle.truncate()
    handle.write(f"pid {os.getpid()}\n")
    handle.flush()
    return handle


def _release_lock(handle: Any) -> None:
    if handle is not None:
        try:
            fcntl.flock(handle, fcntl.LOCK_UN)
        finally:
            handle.close()
