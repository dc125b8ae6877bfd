"""The Ledger API: items, photos and models, recognitions, pick/place steps,
boxes and box sets, PackML transitions, and the restart recovery.

Record before you move
----------------------
Every method that changes something commits (:meth:`LedgerFile.write
<cellctl.ledger.database.LedgerFile.write>`: one transaction, ``synchronous=FULL``)
before it returns, and the API is shaped so that the record is committed
BEFORE the physical step that depends on it::

    ledger.begin_step(item_id, "pick")   # committed: the item is "picking"
    arm.descend(); valves.open(); ...    # the physical step
    ledger.end_step(item_id, "pick", ok=True)

If the controller dies between the two calls, the next :meth:`Ledger.recover`
finds the open step and marks the item ``needs_attention`` with that step and
what the operator should check (exactly once: an item already marked is not
marked again).

Never lose, never duplicate
---------------------------
* Item ids are the primary key; :meth:`Ledger.add_item` of an existing id
  returns the existing record (a re-sent arrival is not a second item).
* :meth:`Ledger.begin_step` of a step that is already open returns it,
  :meth:`Ledger.end_step` of a step that already ended the same way is a
  no-op: a caller that retries after a crash does not double-record.
* The file itself (what is refused, the one-writer lock, migrations) is
  :mod:`cellctl.ledger.database`; the item states and steps are
  :mod:`cellctl.ledger.lifecycle`.

Thread safety: one connection guarded by a lock; every method may be called
from any thread (the PackML listener runs in whichever thread made the
transition).

>>> import tempfile, pathlib
>>> folder = tempfile.TemporaryDirectory()
>>> with Ledger.open(pathlib.Path(folder.name) / "ledger.sqlite3") as book:
...     _ = book.add_item("shirt-7")
...     _ = book.begin_step("shirt-7", "model")
...     [(r.item_id, r.attention_step) for r in book.recover()]
[('shirt-7', 'model')]
>>> folder.cleanup()
"""

from __future__ import annotations

import hashlib
import os
import sqlite3
import uuid
from collections.abc import Callable, Iterable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from cellctl.errors import InputError
from cellctl.ledger.database import LedgerError, LedgerFile, damage_is_ledger_error
from cellctl.ledger.lifecycle import (
    STEP_OF_STATE,
    STEPS,
    ItemState,
    ItemTransitionError,
    attention_check,
    check_transition,
)
from cellctl.ledger.records import (
    ItemRecord,
    RecognitionRecord,
    StepRecord,
    recognition_from_row,
    step_from_row,
)
from cellctl.logs import get_logger

log = get_logger("ledger")


def utc_now() -> datetime:
    return datetime.now(timezone.utc)


def _iso(moment: datetime) -> str:
    return moment.astimezone(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def sha256_file(path: str | Path) -> str:
    """SHA-256 of a file, hex.  A missing or unreadable file is an InputError."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    except OSError as err:
        raise InputError(f"{path}: cannot read for hashing: {err.strerror or err}") from err
    return digest.hexdigest()


class Ledger:
    """The item ledger.  Open with :meth:`open`; use as a context manager."""

    def __init__(self, file: LedgerFile, *, now: Callable[[], datetime]) -> None:
        self._file = file
        self._db = file.connection
        self._lock = file.lock
        self.path = file.path
        self.readonly = file.readonly
        self._now = now
        self.session_id: int | None = None

    # -- opening -----------------------------------------------------------

    @classmethod
    def open(cls, path: str | Path, *, readonly: bool = False, create: bool = True,
             now: Callable[[], datetime] = utc_now) -> "Ledger":
        """Open (or create) the ledger at ``path``.

        Read-write opens migrate the schema and start a session; they do not
        run :meth:`recover` -- the controller calls it once at start-up.
        """
        file = LedgerFile.open(Path(path), readonly=readonly, create=create, stamp=lambda: _iso(now()))
        ledger = cls(file, now=now)
        if not readonly:
            try:
                ledger._start_session()
            except BaseException:
                ledger.close()
                raise
        return ledger

    def _start_session(self) -> None:
        with self._file.write() as cur:
            cur.execute("INSERT INTO sessions(started_at, pid) VALUES (?, ?)", (self._stamp(), os.getpid()))
            self.session_id = cur.lastrowid

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> "Ledger":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- facts about the file ------------------------------------------------

    @property
    def schema_version(self) -> int:
        return self._file.schema_version

    @property
    def journal_mode(self) -> str:
        return self._file.journal_mode

    @property
    def synchronous(self) -> int:
        """2 is FULL."""
        return self._file.synchronous

    def integrity_check(self) -> str:
        return self._file.integrity_check()

    @property
    def file(self) -> LedgerFile:
        """The open file (its lock and connection), for :mod:`cellctl.ledger.outbox`."""
        return self._file

    @damage_is_ledger_error()
    def item_counts(self) -> dict[str, int]:
        """How many items are in each state (states with none are left out)."""
        with self._lock:
            rows = self._db.execute("SELECT state, count(*) FROM items GROUP BY state").fetchall()
        return {row[0]: int(row[1]) for row in rows}

    # -- items -------------------------------------------------------------

    @staticmethod
    def new_item_id() -> str:
        """A fresh unique item id (random, 64 bits)."""
        return f"item-{uuid.uuid4().hex[:16]}"

    def add_item(self, item_id: str | None = None) -> ItemRecord:
        """Record an arrival; idempotent for an id that is already there."""
        item_id = item_id or self.new_item_id()
        _check_id(item_id)
        with self._file.write() as cur:
            now = self._stamp()
            cur.execute(
                "INSERT OR IGNORE INTO items(item_id, state, arrived_at, updated_at) VALUES (?, ?, ?, ?)",
                (item_id, ItemState.ARRIVED.value, now, now),
            )
            if cur.rowcount:
                self._event(cur, item_id, None, ItemState.ARRIVED, None, "arrived", now)
        return self.item(item_id)

    def record_model(self, item_id: str, *, photo_path: str | Path, model_path: str | Path,
                     photo_sha256: str | None = None, model_sha256: str | None = None) -> ItemRecord:
        """Store the model photo and the photo model (path and SHA-256).

        Hashes are computed from the files unless given.  Recording the same
        files again is a no-op; different files for a modelled item are refused.
        """
        photo_hash = photo_sha256 or sha256_file(photo_path)
        model_hash = model_sha256 or sha256_file(model_path)
        with self._file.write() as cur:
            row = self._row(cur, item_id)
            if row["model_sha256"] is not None:
                if (row["photo_sha256"], row["model_sha256"]) == (photo_hash, model_hash):
                    return self._record(cur, item_id)
                raise ItemTransitionError(f"item {item_id}: already has a different model ({row['model_sha256'][:12]}…)")
            state = self._stored_state(row)
            if state is not ItemState.ARRIVED:
                raise ItemTransitionError(f"item {item_id}: a model can be recorded only when arrived, not {state.value}")
            cur.execute(
                "UPDATE items SET photo_path=?, photo_sha256=?, model_path=?, model_sha256=?, updated_at=? "
                "WHERE item_id=?",
                (str(photo_path), photo_hash, str(model_path), model_hash, self._stamp(), item_id),
            )
            return self._record(cur, item_id)

    def begin_step(self, item_id: str, step: str, *, box: str | None = None, detail: str = "") -> StepRecord:
        """Commit that ``step`` starts (before the caller moves anything).

        ``box`` is required for ``place`` and recorded with it.  An open step
        of the same name is returned as it is (idempotent).
        """
        spec = STEPS.get(step)
        if spec is None:
            raise ItemTransitionError(f"unknown step {step!r}; steps are {', '.join(STEPS)}")
        with self._file.write() as cur:
            row = self._row(cur, item_id)
            open_step = self._open_step(cur, item_id)
            if open_step is not None:
                if open_step.step == step:
                    return open_step
                raise ItemTransitionError(
                    f"item {item_id}: cannot begin {step} while {open_step.step} is still open"
                )
            state = self._stored_state(row)
            if state not in spec.requires:
                need = " or ".join(s.value for s in spec.requires)
                raise ItemTransitionError(f"item {item_id}: step {step} needs state {need}, item is {state.value}")
            if step == "place":
                if not box:
                    raise ItemTransitionError(f"item {item_id}: step place needs the box")
                cur.execute("UPDATE items SET box=?, box_set=(SELECT max(box_set) FROM box_sets) WHERE item_id=?",
                            (box, item_id))
            now = self._stamp()
            attempt = cur.execute(
                "SELECT coalesce(max(attempt), 0) + 1 FROM steps WHERE item_id=? AND step=?", (item_id, step)
            ).fetchone()[0]
            cur.execute(
                "INSERT INTO steps(item_id, step, attempt, started_at, detail) VALUES (?, ?, ?, ?, ?)",
                (item_id, step, attempt, now, detail),
            )
            if spec.during is not None:
                self._move(cur, item_id, state, spec.during, step, detail or f"{step} attempt {attempt}", now)
            else:
                cur.execute("UPDATE items SET updated_at=? WHERE item_id=?", (now, item_id))
            return self._open_step(cur, item_id)

    def end_step(self, item_id: str, step: str, *, ok: bool, detail: str = "") -> ItemRecord:
        """Commit the outcome of ``step`` (after the physical step)."""
        spec = STEPS.get(step)
        if spec is None:
            raise ItemTransitionError(f"unknown step {step!r}; steps are {', '.join(STEPS)}")
        outcome = "ok" if ok else "failed"
        with self._file.write() as cur:
            row = self._row(cur, item_id)
            open_step = self._open_step(cur, item_id)
            if open_step is None or open_step.step != step:
                last = cur.execute(
                    "SELECT outcome FROM steps WHERE item_id=? AND step=? ORDER BY attempt DESC LIMIT 1",
                    (item_id, step),
                ).fetchone()
                if open_step is None and last is not None and last["outcome"] == outcome:
                    return self._record(cur, item_id)  # a repeated end_step
                raise ItemTransitionError(f"item {item_id}: step {step} is not open")
            state = self._stored_state(row)
            if ok and step == "model" and row["model_sha256"] is None:
                raise ItemTransitionError(f"item {item_id}: record the model before ending the model step")
            if ok and step == "recognize":
                found = cur.execute(
                    "SELECT count(*) FROM recognitions WHERE item_id=? AND found=1", (item_id,)
                ).fetchone()[0]
                if not found:
                    raise ItemTransitionError(f"item {item_id}: no recognition with found=true recorded")
            now = self._stamp()
            cur.execute(
                "UPDATE steps SET finished_at=?, outcome=?, detail=CASE WHEN ?='' THEN detail ELSE ? END "
                "WHERE item_id=? AND step=? AND attempt=?",
                (now, outcome, detail, detail, item_id, step, open_step.attempt),
            )
            target = spec.on_ok if ok else spec.on_fail
            if target is ItemState.NEEDS_ATTENTION:
                self._attention(cur, item_id, state, step, detail or f"{step} failed", now)
            elif target is not None and target is not state:
                self._move(cur, item_id, state, target, step, detail or f"{step} {outcome}", now)
            else:
                cur.execute("UPDATE items SET updated_at=? WHERE item_id=?", (now, item_id))
            return self._record(cur, item_id)

    def abandon_step(self, item_id: str, step: str, reason: str) -> ItemRecord:
        """End the open ``step`` as ``abandoned``: it stopped before it changed where the
        item is (a place whose carry was refused before the valves opened), so the item
        goes back to the state the step began in (``placing`` -> ``held``).  Idempotent
        once abandoned; any other open step is refused."""
        spec = STEPS.get(step)
        if spec is None:
            raise ItemTransitionError(f"unknown step {step!r}; steps are {', '.join(STEPS)}")
        with self._file.write() as cur:
            row = self._row(cur, item_id)
            open_step = self._open_step(cur, item_id)
            if open_step is None or open_step.step != step:
                last = cur.execute(
                    "SELECT outcome FROM steps WHERE item_id=? AND step=? ORDER BY attempt DESC LIMIT 1",
                    (item_id, step),
                ).fetchone()
                if open_step is None and last is not None and last["outcome"] == "abandoned":
                    return self._record(cur, item_id)
                raise ItemTransitionError(f"item {item_id}: step {step} is not open")
            state = self._stored_state(row)
            now = self._stamp()
            cur.execute("UPDATE steps SET finished_at=?, outcome='abandoned', detail=? "
                        "WHERE item_id=? AND step=? AND attempt=?",
                        (now, reason, item_id, step, open_step.attempt))
            if state is not spec.requires[0]:
                self._move(cur, item_id, state, spec.requires[0], step, f"{step} abandoned: {reason}", now)
            else:
                cur.execute("UPDATE items SET updated_at=? WHERE item_id=?", (now, item_id))
            return self._record(cur, item_id)

    def record_recognition(self, item_id: str, *, x_mm: float, y_mm: float, z_mm: float, theta_deg: float,
                           fitness: float, found: bool, elapsed_ms: float | None = None) -> int:
        """Store one recognition result (each iteration of the approach loop)."""
        values = (x_mm, y_mm, z_mm, theta_deg, fitness)
        if not all(isinstance(v, (int, float)) and v == v and abs(v) != float("inf") for v in values):
            raise InputError(f"item {item_id}: recognition values must be finite numbers, got {values}")
        with self._file.write() as cur:
            self._row(cur, item_id)
            iteration = cur.execute(
                "SELECT coalesce(max(iteration), 0) + 1 FROM recognitions WHERE item_id=?", (item_id,)
            ).fetchone()[0]
            cur.execute(
                "INSERT INTO recognitions(item_id, iteration, x_mm, y_mm, z_mm, theta_deg, fitness, found, "
                "elapsed_ms, recognized_at) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (item_id, iteration, *map(float, values), int(bool(found)), elapsed_ms, self._stamp()),
            )
            return iteration

    def reject(self, item_id: str, reason: str) -> ItemRecord:
        """Reject the item (closing its open step); idempotent when already rejected."""
        with self._file.write() as cur:
            row = self._row(cur, item_id)
            state = self._stored_state(row)
            if state is ItemState.REJECTED:
                return self._record(cur, item_id)
            check_transition(item_id, state, ItemState.REJECTED)
            now = self._stamp()
            open_step = self._close_open_step(cur, item_id, "rejected", now)
            self._move(cur, item_id, state, ItemState.REJECTED, open_step, reason, now)
            cur.execute("UPDATE items SET reject_reason=? WHERE item_id=?", (reason, item_id))
            return self._record(cur, item_id)

    def mark_attention(self, item_id: str, reason: str, *, step: str | None = None) -> ItemRecord:
        """Ask the operator to look at the item; idempotent when already marked."""
        with self._file.write() as cur:
            row = self._row(cur, item_id)
            state = self._stored_state(row)
            if state is ItemState.NEEDS_ATTENTION:
                return self._record(cur, item_id)
            check_transition(item_id, state, ItemState.NEEDS_ATTENTION)
            now = self._stamp()
            open_step = self._close_open_step(cur, item_id, "interrupted", now)
            self._attention(cur, item_id, state, step or open_step or STEP_OF_STATE[state], reason, now)
            return self._record(cur, item_id)

    def resolve(self, item_id: str, outcome: ItemState | str, note: str) -> ItemRecord:
        """The operator's decision for an item that needs attention."""
        target = ItemState(outcome)
        with self._file.write() as cur:
            row = self._row(cur, item_id)
            state = self._stored_state(row)
            check_transition(item_id, state, target)
            if state is not ItemState.NEEDS_ATTENTION:
                raise ItemTransitionError(f"item {item_id}: resolve is for items that need attention, not {state.value}")
            now = self._stamp()
            self._move(cur, item_id, state, target, None, f"operator: {note}", now)
            if target is ItemState.REJECTED:
                cur.execute("UPDATE items SET reject_reason=? WHERE item_id=?", (f"operator: {note}", item_id))
            return self._record(cur, item_id)

    # -- box sets ----------------------------------------------------------------

    @property
    def box_set(self) -> int:
        """The number of the box set in the rack now (1 for a new ledger)."""
        with self._lock:
            row = self._db.execute("SELECT max(box_set) FROM box_sets").fetchone()
        return int(row[0] or 1)

    def boxes_in_use(self) -> list[str]:
        """Boxes of the current set that an item was given: placed in, on its way
        to, or perhaps in (one that needs attention after its place began).  A box
        once given is not given again within its set, whatever became of the item."""
        with self._lock:
            rows = self._db.execute(
                "SELECT DISTINCT box FROM items WHERE box IS NOT NULL "
                "AND box_set = (SELECT max(box_set) FROM box_sets) ORDER BY box"
            ).fetchall()
        return [row[0] for row in rows]

    def exchange_boxes(self, note: str) -> int:
        """The operator shipped the boxes in the rack and put in empty ones: a new
        box set starts; returns its number.

        Refused while an item is in the pads or on its way to a box (held,
        placing, or a place step open): that item's box is still in the rack.
        """
        if not note.strip():
            raise ItemTransitionError("a box exchange needs a note (who shipped the boxes, where to)")
        with self._file.write() as cur:
            busy = cur.execute(
                "SELECT item_id, state FROM items WHERE state IN (?, ?, ?) OR item_id IN "
                "(SELECT item_id FROM steps WHERE step = 'place' AND finished_at IS NULL) ORDER BY rowid",
                (ItemState.PICKING.value, ItemState.HELD.value, ItemState.PLACING.value),
            ).fetchall()
            if busy:
                items = ", ".join(f"{row['item_id']} ({row['state']})" for row in busy)
                raise ItemTransitionError(
                    f"boxes not exchanged: {items} is in the pads or on its way to a box; "
                    "let the cell place it (or resolve it) first"
                )
            number = cur.execute("SELECT coalesce(max(box_set), 0) + 1 FROM box_sets").fetchone()[0]
            cur.execute("INSERT INTO box_sets(box_set, started_at, session_id, note) VALUES (?, ?, ?, ?)",
                        (number, self._stamp(), self.session_id, note.strip()))
        log.info("boxes_exchanged", box_set=number, note=note.strip())
        return int(number)

    def box_sets(self) -> list[dict[str, Any]]:
        """Every box set: number, started_at, note, and how many items were placed in it."""
        with self._lock:
            rows = self._db.execute(
                "SELECT b.box_set, b.started_at, b.note, "
                "(SELECT count(*) FROM items i WHERE i.box_set = b.box_set AND i.state = ?) AS placed "
                "FROM box_sets b ORDER BY b.box_set", (ItemState.PLACED.value,),
            ).fetchall()
        return [{key: row[key] for key in ("box_set", "started_at", "note", "placed")} for row in rows]

    # An id of the table scan that its key does not find (ItemTransitionError, or a None row:
    # TypeError): the index disagrees with the table.
    @damage_is_ledger_error(ItemTransitionError, TypeError)
    def recover(self) -> list[ItemRecord]:
        """After a restart: mark every item caught mid-cycle ``needs_attention``.

        Items in a final state or already marked are left alone, so calling
        this twice (or after two restarts) marks each item exactly once.
        """
        with self._file.write() as cur:
            rows = cur.execute(
                "SELECT item_id, state FROM items WHERE state NOT IN (?, ?, ?) ORDER BY rowid",
                (ItemState.PLACED.value, ItemState.REJECTED.value, ItemState.NEEDS_ATTENTION.value),
            ).fetchall()
            now = self._stamp()
            marked = []
            for row in rows:
                state = self._stored_state(row)
                open_step = self._close_open_step(cur, row["item_id"], "interrupted", now)
                step = open_step or STEP_OF_STATE[state]
                what = f"during step {step}" if open_step else f"with the item {state.value}"
                self._attention(cur, row["item_id"], state, step, f"controller restarted {what}", now)
                marked.append(row["item_id"])
            if self.session_id is not None:
                cur.execute("UPDATE sessions SET recovered_items=? WHERE session_id=?", (len(marked), self.session_id))
            records = [self._record(cur, item_id) for item_id in marked]
        if records:
            log.warning("ledger_recovered", items=[r.item_id for r in records])
        return records

    # -- PackML transitions --------------------------------------------------

    def record_transition(self, transition: Any) -> None:
        """A :class:`~cellctl.supervisor.packml.PackMLMachine` listener."""
        command = transition.command.title if transition.command is not None else None
        with self._file.write() as cur:
            cur.execute(
                "INSERT INTO transitions(at, sequence, from_state, to_state, from_name, to_name, command, "
                "unit_mode, source, reason, session_id) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (self._stamp(), transition.sequence, int(transition.from_state), int(transition.to_state),
                 transition.from_state.title, transition.to_state.title, command, transition.mode.title,
                 transition.source, transition.reason, self.session_id),
            )

    @damage_is_ledger_error()
    def transitions(self, limit: int | None = None) -> list[dict[str, Any]]:
        """Recorded machine transitions, oldest first (the last ``limit``)."""
        with self._lock:
            rows = self._db.execute(
                "SELECT * FROM (SELECT * FROM transitions ORDER BY id DESC LIMIT ?) ORDER BY id",
                (-1 if limit is None else int(limit),),
            ).fetchall()
        return [dict(row) for row in rows]

    # -- reading -------------------------------------------------------------

    @damage_is_ledger_error()
    def item(self, item_id: str) -> ItemRecord:
        with self._lock:
            cur = self._db.cursor()
            try:
                return self._record(cur, item_id)
            finally:
                cur.close()

    @damage_is_ledger_error(ItemTransitionError)  # ids come from the table: "unknown" means a damaged index
    def items(self, states: Iterable[ItemState | str] | None = None, limit: int | None = None) -> list[ItemRecord]:
        """Items in arrival order (the last ``limit``), optionally of some states."""
        wanted = [ItemState(s).value for s in states] if states is not None else None
        where = f"WHERE state IN ({','.join('?' * len(wanted))})" if wanted else ""
        with self._lock:
            cur = self._db.cursor()
            try:
                ids = [r[0] for r in cur.execute(
                    # rowid is the arrival order, whatever the wall clock did meanwhile.
                    f"SELECT item_id FROM (SELECT item_id, rowid AS r FROM items {where} "
                    "ORDER BY r DESC LIMIT ?) ORDER BY r",
                    (*(wanted or ()), -1 if limit is None else int(limit)),
                )]
                return [self._record(cur, item_id) for item_id in ids]
            finally:
                cur.close()

    def items_as_dicts(self, limit: int | None = None) -> list[dict[str, Any]]:
        return [record.as_dict() for record in self.items(limit=limit)]

    @damage_is_ledger_error()
    def steps(self, item_id: str) -> list[StepRecord]:
        with self._lock:
            rows = self._db.execute(
                "SELECT * FROM steps WHERE item_id=? ORDER BY id", (item_id,)
            ).fetchall()
        return [step_from_row(row) for row in rows]

    @damage_is_ledger_error()
    def recognitions(self, item_id: str) -> list[RecognitionRecord]:
        with self._lock:
            rows = self._db.execute(
                "SELECT * FROM recognitions WHERE item_id=? ORDER BY iteration", (item_id,)
            ).fetchall()
        return [recognition_from_row(row) for row in rows]

    @damage_is_ledger_error()
    def item_events(self, item_id: str) -> list[dict[str, Any]]:
        with self._lock:
            rows = self._db.execute("SELECT * FROM item_events WHERE item_id=? ORDER BY id", (item_id,)).fetchall()
        return [dict(row) for row in rows]

    # -- internals -----------------------------------------------------------


    def _stamp(self) -> str:
        return _iso(self._now())

    def _stored_state(self, row: sqlite3.Row) -> ItemState:
        """The state column as an ItemState; a value no cellctl writes means a damaged
        file that ``quick_check`` let through (it checks pages and indexes, not what a column holds)."""
        try:
            return ItemState(row["state"])
        except ValueError as err:
            raise LedgerError(f"{self.path}: ledger is corrupt (item {row['item_id']!r} has the unknown "
                              f"state {row['state']!r}); it was not modified") from err

    def _row(self, cur: sqlite3.Cursor, item_id: str) -> sqlite3.Row:
        row = cur.execute("SELECT * FROM items WHERE item_id=?", (item_id,)).fetchone()
        if row is None:
            raise ItemTransitionError(f"unknown item {item_id!r}")
        return row

    def _open_step(self, cur: sqlite3.Cursor, item_id: str) -> StepRecord | None:
        row = cur.execute(
            "SELECT * FROM steps WHERE item_id=? AND finished_at IS NULL ORDER BY id DESC LIMIT 1", (item_id,)
        ).fetchone()
        return step_from_row(row) if row is not None else None

    def _close_open_step(self, cur: sqlite3.Cursor, item_id: str, outcome: str, now: str) -> str | None:
        open_step = self._open_step(cur, item_id)
        if open_step is None:
            return None
        cur.execute("UPDATE steps SET finished_at=?, outcome=? WHERE item_id=? AND step=? AND attempt=?",
                    (now, outcome, item_id, open_step.step, open_step.attempt))
        return open_step.step

    def _move(self, cur: sqlite3.Cursor, item_id: str, old: ItemState, new: ItemState,
              step: str | None, detail: str, now: str) -> None:
        check_transition(item_id, old, new)
        finished = now if new.is_final else None
        cur.execute("UPDATE items SET state=?, updated_at=?, finished_at=? WHERE item_id=?",
                    (new.value, now, finished, item_id))
        self._event(cur, item_id, old, new, step, detail, now)

    def _attention(self, cur: sqlite3.Cursor, item_id: str, old: ItemState, step: str, reason: str, now: str) -> None:
        box = cur.execute("SELECT box FROM items WHERE item_id=?", (item_id,)).fetchone()[0]
        self._move(cur, item_id, old, ItemState.NEEDS_ATTENTION, step, reason, now)
        cur.execute(
            "UPDATE items SET attention_step=?, attention_reason=?, attention_check=?, attention_session=? "
            "WHERE item_id=?",
            (step, reason, attention_check(step, box), self.session_id, item_id),
        )

    def _event(self, cur: sqlite3.Cursor, item_id: str, old: ItemState | None, new: ItemState,
               step: str | None, detail: str, now: str) -> None:
        cur.execute(
            "INSERT INTO item_events(item_id, at, from_state, to_state, step, detail) VALUES (?, ?, ?, ?, ?, ?)",
            (item_id, now, old.value if old else None, new.value, step, detail),
        )

    def _record(self, cur: sqlite3.Cursor, item_id: str) -> ItemRecord:
        row = self._row(cur, item_id)
        open_step = self._open_step(cur, item_id)
        pose_row = cur.execute(
            "SELECT * FROM recognitions WHERE item_id=? ORDER BY iteration DESC LIMIT 1", (item_id,)
        ).fetchone()
        return ItemRecord(
            item_id=row["item_id"], state=self._stored_state(row), arrived_at=row["arrived_at"],
            updated_at=row["updated_at"], finished_at=row["finished_at"], photo_path=row["photo_path"],
            photo_sha256=row["photo_sha256"], model_path=row["model_path"], model_sha256=row["model_sha256"],
            box=row["box"], reject_reason=row["reject_reason"], attention_step=row["attention_step"],
            attention_reason=row["attention_reason"], attention_check=row["attention_check"],
            current_step=open_step.step if open_step else None,
            pose=recognition_from_row(pose_row) if pose_row is not None else None,
            box_set=row["box_set"],
        )




def _check_id(item_id: str) -> None:
    if not isinstance(item_id, str) or not item_id.strip() or len(item_id) > 128 or not item_id.isprintable():
        raise InputError(f"item id must be 1-128 printable characters, got {item_id!r}")
