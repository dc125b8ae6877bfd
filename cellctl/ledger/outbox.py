"""The outbox: the ledger's events waiting for the plant's broker.

Store and forward
-----------------
Triggers of schema v4 (:mod:`cellctl.ledger.schema`) insert a row into
``outbox`` inside the very transaction that records what it describes, so an
event exists if and only if its record was committed (a SIGKILL between the
two is impossible: there is no "between").  The publisher reads the rows in
``seq`` order (:meth:`Outbox.pending`), hands them to the broker and deletes a
row only once the broker acknowledged it (:meth:`Outbox.acknowledge`, after
the MQTT PUBACK).  A row published but not yet deleted when the process dies
is published again: delivery is at least once, and every event carries a
unique ``id`` by which a consumer drops the second copy.  ``seq`` only grows
(AUTOINCREMENT: never reused, even after deletes), so the order of one cell's
events, and with it of one item's, is the order of the rows.

What is written
---------------
========================  =====================================================
``event``                 fields besides ``id``, ``seq``, ``event``, ``item``, ``time``
========================  =====================================================
``recorded``              (an item arrived)
``placed``                ``box``, ``box_set``
``rejected``              ``reason``, ``step``
``flagged``               ``reason``, ``step`` (the item needs an operator)
``resolved``              ``outcome`` (``placed``/``rejected``/``arrived``), ``note``,
                          ``box`` and ``box_set`` when placed
``box_set_exchanged``     ``box_set`` (the closed set), ``next_box_set``, ``note``,
                          ``items`` and ``unconfirmed``: ``[{"item", "box"}]``
``state``                 ``from``, ``to``, ``state_current``, ``command``,
                          ``unit_mode``, ``source``, ``reason`` (PackML)
========================  =====================================================

The bound
---------
The triggers write only while the outbox is enabled (:meth:`Outbox.enable`
with its limit: a cell with a broker).  With ``limit`` rows waiting, an item
event or a box exchange is refused: the ledger write fails with
``outbox full: ...`` and the cell stops before it moves (record before you
move) rather than lose an event; a state change is skipped instead (the
retained state topic carries the latest).  :meth:`Outbox.fill` and
:func:`fill_message` say how full it is.

>>> import tempfile, pathlib
>>> from cellctl.ledger import Ledger
>>> folder = tempfile.TemporaryDirectory()
>>> with Ledger.open(pathlib.Path(folder.name) / "ledger.sqlite3") as book:
...     outbox = Outbox(book)
...     outbox.enable(limit=2)
...     _ = book.add_item("shirt-7")
...     [(e.seq, e.event, e.item_id) for e in outbox.pending()]
[(1, 'recorded', 'shirt-7')]
>>> folder.cleanup()
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from cellctl.ledger.database import LedgerError, damage_is_ledger_error

if TYPE_CHECKING:
    from cellctl.ledger.api import Ledger

#: The version of the event messages (``"schema"`` in each); docs/plant.md.
EVENT_SCHEMA_VERSION = 1
#: Events of an item (``item`` set); the others describe the cell.
ITEM_EVENTS = ("recorded", "placed", "rejected", "flagged", "resolved")
#: Share of the limit above which :func:`fill_message` warns.
WARN_FILL = 0.8


@dataclass(frozen=True)
class OutboxEvent:
    """One row of ``outbox``."""

    seq: int
    event_id: str
    event: str
    item_id: str | None
    at: str
    fields: dict[str, Any]

    def message(self) -> dict[str, Any]:
        """The JSON object a consumer receives (the fields of docs/plant.md)."""
        return {"schema": EVENT_SCHEMA_VERSION, "id": self.event_id, "seq": self.seq, "event": self.event,
                "item": self.item_id, "time": self.at, **self.fields}


@dataclass(frozen=True)
class OutboxFill:
    """How many events wait for the broker, the bound, and since when."""

    waiting: int
    limit: int | None
    oldest_at: str | None

    @property
    def enabled(self) -> bool:
        return self.limit is not None

    @property
    def full(self) -> bool:
        return self.limit is not None and self.waiting >= self.limit


def fill_message(fill: OutboxFill) -> str | None:
    """One line for the operator when the outbox is full or nearly so, else None.

    >>> fill_message(OutboxFill(10, 100, "t0")) is None
    True
    >>> fill_message(OutboxFill(100, 100, "2026-01-01T00:00:00.000Z"))
    'outbox full: 100 events not acknowledged by the broker since 2026-01-01T00:00:00.000Z; the cell records nothing more until the broker takes them'
    """
    if fill.limit is None or fill.waiting < WARN_FILL * fill.limit:
        return None
    if fill.full:
        return (f"outbox full: {fill.waiting} events not acknowledged by the broker since {fill.oldest_at}; "
                "the cell records nothing more until the broker takes them")
    return (f"outbox {fill.waiting}/{fill.limit} events waiting for the broker since {fill.oldest_at}; "
            "the cell stops recording when it is full")


class Outbox:
    """The outbox of one open :class:`~cellctl.ledger.Ledger` (same file, lock and connection)."""

    def __init__(self, ledger: "Ledger") -> None:
        self._file = ledger.file
        self.path = self._file.path

    def enable(self, *, limit: int) -> None:
        """Start writing events, refusing item events once ``limit`` wait."""
        if not isinstance(limit, int) or isinstance(limit, bool) or limit < 1:
            raise LedgerError(f"outbox limit must be a positive integer, got {limit!r}")
        if self.fill().limit == limit:
            return  # no write: a daemon's start adds none to the ledger's life
        with self._file.write() as cur:
            cur.execute("INSERT OR REPLACE INTO meta(key, value) VALUES ('outbox_limit', ?)", (str(limit),))

    def disable(self) -> None:
        """Stop writing events (a cell without a broker); waiting ones stay.  No write
        when already disabled (every start of a daemon without a broker calls it)."""
        if not self.fill().enabled:
            return
        with self._file.write() as cur:
            cur.execute("DELETE FROM meta WHERE key = 'outbox_limit'")

    @damage_is_ledger_error(ValueError, KeyError)
    def pending(self, *, after: int = 0, limit: int = 100) -> list[OutboxEvent]:
        """Up to ``limit`` waiting events with ``seq > after``, oldest first."""
        with self._file.lock:
            rows = self._file.connection.execute(
                "SELECT seq, event_id, event, item_id, at, fields FROM outbox WHERE seq > ? ORDER BY seq LIMIT ?",
                (int(after), int(limit)),
            ).fetchall()
        return [OutboxEvent(row["seq"], row["event_id"], row["event"], row["item_id"], row["at"],
                            json.loads(row["fields"])) for row in rows]

    def acknowledge(self, seqs: Iterable[int]) -> int:
        """Delete the events the broker acknowledged; returns how many were there."""
        wanted = sorted({int(s) for s in seqs})
        if not wanted:
            return 0
        with self._file.write() as cur:
            cur.executemany("DELETE FROM outbox WHERE seq = ?", [(s,) for s in wanted])
            return cur.rowcount

    @damage_is_ledger_error(ValueError)
    def fill(self) -> OutboxFill:
        with self._file.lock:
            db = self._file.connection
            limit = db.execute("SELECT value FROM meta WHERE key = 'outbox_limit'").fetchone()
            waiting, oldest = db.execute("SELECT count(*), min(at) FROM outbox").fetchone()
        return OutboxFill(int(waiting), int(limit[0]) if limit is not None else None, oldest)
