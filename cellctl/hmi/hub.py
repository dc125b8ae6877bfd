"""ONE poll loop on the daemon, shared by every browser tab.

:class:`Hub` asks the daemon for ``status`` every ``period_s`` (and ``io`` for the
stack light's lamps), the ledger's ``items`` only when the cycle's count of
finished items or the state changed (or every :data:`ITEMS_EVERY_S`), and builds one
*overview* (:func:`overview`) that it hands to every subscriber (one bounded queue
per open event stream: a slow tab drops old overviews, never holds up the loop).
So N tabs cost the daemon what one does.

When the daemon does not answer, the overview says so (``connected`` false and
the reason) and shows no state: a stale state on a panel would look like the
cell's.

>>> view = overview({"state": "Execute", "unit_mode": "Production", "valid_commands": ["Stop", "Abort"],
...                  "attention": [], "cycle": {"item": "item-1", "step": "pick"}},
...                 {"outputs": {"light_green": True}},
...                 [{"state": "placed", "finished_at": "2026-01-01T10:30:00+00:00"}, {"state": "needs_attention"}],
...                 now_iso="2026-01-01T11:00:00+00:00")
>>> view["state"], view["commands"], view["stack_light"]["green"], view["counters"]
('Execute', ['stop', 'abort'], True, {'placed': 1, 'rejected': 0, 'flagged': 1, 'per_hour': 1, 'of_items': 2})
"""

from __future__ import annotations

import asyncio
import datetime as dt
import time
from pathlib import Path
from typing import Any

from cellctl.daemon.client import ControlClient
from cellctl.errors import CellError
from cellctl.logs import get_logger

log = get_logger("hmi.hub")

PERIOD_S = 0.5
ITEMS_EVERY_S = 10.0
#: The ledger's last items the counters cover (the daemon's ``items`` limit).
ITEMS_LIMIT = 10_000
LAMPS = ("green", "amber", "red", "buzzer")


def overview(status: dict[str, Any], io: dict[str, Any] | None, items: list[dict[str, Any]] | None, *,
             now_iso: str | None = None) -> dict[str, Any]:
    """What the overview page shows, from the daemon's answers (nothing else)."""
    cycle = status.get("cycle") or {}
    outputs = (io or {}).get("outputs") or {}
    view: dict[str, Any] = {
        "connected": True,
        "state": status.get("state"),
        "unit_mode": status.get("unit_mode"),
        "in_state_s": status.get("in_state_s"),
        "commands": [str(c).lower() for c in status.get("valid_commands", [])],
        "attention": [{"what": a.get("what", ""), "do": a.get("do", "")} for a in status.get("attention", [])],
        "stack_light": {lamp: outputs.get(f"light_{lamp}") if lamp != "buzzer" else outputs.get("buzzer")
                        for lamp in LAMPS},
        "item": cycle.get("item"),
        "step": cycle.get("step"),
        "last_error": cycle.get("last_error") or status.get("acting_error") or "",
        "boxes": cycle.get("boxes"),
        "homed": status.get("homed"),
    }
    if items is not None:
        view["counters"] = counters(items, now_iso=now_iso)
    return view


def counters(items: list[dict[str, Any]], *, now_iso: str | None = None) -> dict[str, int]:
    """Placed, rejected and flagged (needs attention) among ``items``; ``per_hour``: the items
    finished (placed or rejected) in the last hour."""
    now = dt.datetime.fromisoformat(now_iso) if now_iso else dt.datetime.now(dt.timezone.utc)
    hour_ago = now - dt.timedelta(hours=1)
    placed = sum(1 for i in items if i.get("state") == "placed")
    rejected = sum(1 for i in items if i.get("state") == "rejected")
    flagged = sum(1 for i in items if i.get("state") == "needs_attention")
    recent = 0
    for item in items:
        finished = item.get("finished_at")
        if item.get("state") in ("placed", "rejected") and finished:
            try:
                when = dt.datetime.fromisoformat(finished)
            except ValueError:
                continue
            if when.tzinfo is None:
                when = when.replace(tzinfo=dt.timezone.utc)
            recent += when >= hour_ago
    return {"placed": placed, "rejected": rejected, "flagged": flagged, "per_hour": recent, "of_items": len(items)}


class Hub:
    """The poll loop (:meth:`run`, an asyncio task) and its subscribers."""

    def __init__(self, socket: str | Path, *, period_s: float = PERIOD_S, timeout_s: float = 5.0) -> None:
        self.socket = Path(socket)
        self.period_s = period_s
        self.timeout_s = timeout_s
        self.latest: dict[str, Any] = {"connected": False, "error": "not asked yet"}
        self.polls = 0  # daemon round trips of the loop (status + io + items): the load it puts on the daemon
        self._subscribers: set[asyncio.Queue] = set()
        self._client: ControlClient | None = None
        self._items: list[dict[str, Any]] | None = None
        self._items_key: tuple[Any, ...] | None = None
        self._items_at = 0.0
        self._loop: asyncio.AbstractEventLoop | None = None

    # -- subscribers (one per open event stream) -------------------------------

    def subscribe(self) -> asyncio.Queue:
        queue: asyncio.Queue = asyncio.Queue(maxsize=1)
        queue.put_nowait(self.latest)
        self._subscribers.add(queue)
        return queue

    def unsubscribe(self, queue: asyncio.Queue) -> None:
        self._subscribers.discard(queue)

    @property
    def items(self) -> list[dict[str, Any]] | None:
        """The ledger's items of the last round that asked for them (None: not asked yet)."""
        return self._items

    @property
    def subscribers(self) -> int:
        return len(self._subscribers)

    def end_streams(self) -> None:
        """Tell every open event stream to end (``None`` in its queue): at shutdown, so that
        the server's graceful stop does not wait for streams that never end by themselves."""
        for queue in self._subscribers:
            if queue.full():
                queue.get_nowait()
            queue.put_nowait(None)

    def end_streams_threadsafe(self) -> None:
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self.end_streams)

    def publish(self, view: dict[str, Any]) -> None:
        self.latest = view
        for queue in self._subscribers:
            if queue.full():  # a slow tab gets the newest overview, not a backlog
                queue.get_nowait()
            queue.put_nowait(view)

    # -- the loop ----------------------------------------------------------------

    async def run(self) -> None:
        self._loop = asyncio.get_running_loop()
        try:
            while True:
                self.publish(await asyncio.to_thread(self.poll))
                await asyncio.sleep(self.period_s)
        finally:
            self.close()

    def poll(self) -> dict[str, Any]:
        """One round: the daemon's answers → the overview (blocking; runs in a worker thread)."""
        try:
            if self._client is None:
                self._client = ControlClient(self.socket, timeout_s=self.timeout_s)
                self._client.connect()
            status = self._client.call({"cmd": "status"})["status"]
            io = self._client.call({"cmd": "io"})["io"]
            self.polls += 2
            cycle = status.get("cycle") or {}
            key = (status.get("state"), cycle.get("items_done"), len(status.get("attention", [])))
            if self._items is None or key != self._items_key or time.monotonic() - self._items_at > ITEMS_EVERY_S:
                self._items = self._client.call({"cmd": "items", "limit": ITEMS_LIMIT})["items"]
                self._items_key, self._items_at = key, time.monotonic()
                self.polls += 1
        except (CellError, OSError, KeyError, TypeError) as err:
            self.close()
            return {"connected": False, "error": str(err) or type(err).__name__}
        return overview(status, io, self._items)

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None
