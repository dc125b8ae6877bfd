"""The panel's item, items and events pages, and what they read from the daemon.

==================================  =======  ===============================================
path                                method   what
==================================  =======  ===============================================
``/item``                           GET      the current item page
``/items``                          GET      the items and boxes page
``/event-log``                      GET      the events page (alarms, state changes, who)
``/api/current``                    GET      the item the cycle works on (or the newest)
                                             with its history (the daemon's ``item``)
``/api/picture/{item}/{kind}``      GET      ``entry`` or ``overlay`` of an item (JPEG;
                                             ``?v=``: the model hash or recognition time)
``/api/items``                      GET      the ledger's items, newest first; filters
                                             ``state``, ``flagged=1``, ``q`` (text in the
                                             id, box or reasons), ``limit``
``/api/items/{item}``               GET      one item with its history (``item``)
``/api/resolve``                    POST     ``{"item", "outcome", "note"}`` → the daemon's
                                             ``resolve_item``, on behalf of the user (CSRF)
``/api/packing-list.csv``, ``.json``  GET    the box set's packing list (``?box_set=N``;
                                             default the set in the rack)
``/api/event-log``                  GET      alarms, state changes and commands, newest
                                             first (login: it names who acted)
==================================  =======  ===============================================

Where each thing comes from: the item list, the counters and the live step come
from the hub's one poll loop (:mod:`cellctl.hmi.hub`); the pages follow the hub's
event stream and ask for more only when what they show changed.  What the hub
does not poll -- pictures, an item's history, the events -- is asked of the
daemon by one shared :class:`Cache`: however many tabs are open, each answer is
fetched once per change (the key) and shared.  A download or a click on an item
is one request.
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import csv
import datetime as dt
import io
import re
import time
from collections import OrderedDict
from pathlib import Path
from typing import Any, Awaitable, Callable

from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Route

from cellctl.daemon.protocol import ITEM_PATTERN, MAX_EVENTS, MAX_NOTE_CHARS
from cellctl.hmi.app import (
    _NO_STORE,
    HTTP_FOR_CODE,
    STATIC,
    _error,
    _json_body,
    _same_origin,
    _send,
)
from cellctl.hmi.auth import SessionStore
from cellctl.hmi.hub import ITEMS_LIMIT, Hub
from cellctl.logs import get_logger

log = get_logger("hmi.pages")

#: Item states of the ledger (cellctl.ledger.ItemState), for the filter.
ITEM_STATES = ("arrived", "modelled", "at_pick", "recognized", "picking", "held", "placing", "placed", "rejected",
               "needs_attention")
#: The most items one ``/api/items`` answer lists.
MAX_LISTED = 500
#: State changes and commands the events page shows.
EVENTS_SHOWN = 200
#: An answer of the daemon that nothing invalidated is asked again after this (s).
FRESH_S = 5.0
#: A command's audit record and its state change lie within this (s) of each other: the daemon
#: writes "accepted" right after the machine took the command, and the ledger stamps the
#: transition when its recorder thread commits it (cellctl.ledger.recorder), a few ms apart.
ACTED_WITHIN_S = 2.0
#: Transition sources that are alarms (the cell stopped itself), not an operator's doing.
ALARM_SOURCES = ("interlock", "storage", "cycle")
#: The pages' reads in flight at once (each a short connection to the daemon, which admits
#: only a few per user: cellctl.daemon.server.CONNECTIONS_PER_USER).
MAX_READS = 2
PACKING_COLUMNS = ("box_set", "box", "item_id", "state", "confirmed", "finished_at")


class Cache:
    """The daemon's answers by key, fetched once per key however many ask at once (bounded)."""

    def __init__(self, size: int = 16) -> None:
        self.size = size
        self._values: OrderedDict[Any, tuple[float, Any]] = OrderedDict()
        self._locks: dict[Any, asyncio.Lock] = {}
        self.fetches = 0

    async def get(self, key: Any, fetch: Callable[[], Awaitable[dict[str, Any]]], *,
                  fresh_s: float | None = None) -> dict[str, Any]:
        """The daemon's reply for ``key`` (younger than ``fresh_s``; None: for ever), fetched
        now if there is none; a refusal is handed on and not kept (the next caller asks again)."""
        lock = self._locks.setdefault(key, asyncio.Lock())
        async with lock:
            hit = self._values.get(key)
            if hit is not None and (fresh_s is None or time.monotonic() - hit[0] < fresh_s):
                return hit[1]
            value = await fetch()
            self.fetches += 1
            if not value.get("ok"):
                self._values.pop(key, None)
                self._locks.pop(key, None)  # bounded: only kept keys (and those in flight) have a lock
                return value
            self._values[key] = (time.monotonic(), value)
            self._values.move_to_end(key)
            while len(self._values) > self.size:
                old, _ = self._values.popitem(last=False)
                self._locks.pop(old, None)
            return value


def current_item(view: dict[str, Any], items: list[dict[str, Any]] | None) -> dict[str, Any] | None:
    """The item the cycle works on (``status.cycle.item``), else the newest item of the ledger.

    >>> items = [{"item_id": "a", "state": "placed"}, {"item_id": "b", "state": "held"}]
    >>> current_item({"item": "b"}, items)["item_id"], current_item({"item": None}, items)["item_id"]
    ('b', 'b')
    >>> current_item({"item": "c"}, items) is None, current_item({}, []) is None
    (True, True)
    """
    wanted = view.get("item")
    for item in reversed(items or []):
        if wanted is None or item.get("item_id") == wanted:
            return item
    return None


def filter_items(items: list[dict[str, Any]], *, state: str = "", flagged: bool = False, text: str = "",
                 limit: int = MAX_LISTED) -> list[dict[str, Any]]:
    """``items`` (oldest first) newest first, of ``state``, flagged only, containing ``text``.

    >>> rows = [{"item_id": "item-1", "state": "placed", "box": "B-1"},
    ...         {"item_id": "item-2", "state": "needs_attention", "attention": {"reason": "vacuum lost"}},
    ...         {"item_id": "item-3", "state": "rejected", "reject_reason": "not found"}]
    >>> [r["item_id"] for r in filter_items(rows)]
    ['item-3', 'item-2', 'item-1']
    >>> [r["item_id"] for r in filter_items(rows, flagged=True)], [r["item_id"] for r in filter_items(rows, text="b-1")]
    (['item-2'], ['item-1'])
    >>> [r["item_id"] for r in filter_items(rows, text="VACUUM")], filter_items(rows, state="placed")[0]["box"]
    (['item-2'], 'B-1')
    """
    needle = text.strip().lower()
    out = []
    for item in reversed(items):
        if state and item.get("state") != state:
            continue
        if flagged and item.get("state") != "needs_attention":
            continue
        if needle:
            attention = item.get("attention") or {}
            words = (item.get("item_id"), item.get("box"), item.get("reject_reason"), attention.get("reason"),
                     attention.get("step"))
            if not any(needle in str(w).lower() for w in words if w):
                continue
        out.append(item)
        if len(out) >= limit:
            break
    return out


def packing_list(items: list[dict[str, Any]], box_set: int) -> list[dict[str, Any]]:
    """Item → box of one box set, by box: the items placed (``confirmed``) and those flagged
    after their place began (``confirmed`` false: an operator checks the box), as the ledger's
    packing list of a shipped set has them (docs/plant.md, ``box_set_exchanged``).

    >>> rows = [{"item_id": "i2", "state": "placed", "box": "B-2", "box_set": 1, "finished_at": "t2"},
    ...         {"item_id": "i1", "state": "placed", "box": "B-1", "box_set": 1, "finished_at": "t1"},
    ...         {"item_id": "i3", "state": "rejected", "box": None, "box_set": None},
    ...         {"item_id": "i4", "state": "needs_attention", "box": "B-3", "box_set": 1},
    ...         {"item_id": "i5", "state": "placed", "box": "B-1", "box_set": 2}]
    >>> [(r["box"], r["item_id"], r["confirmed"]) for r in packing_list(rows, 1)]
    [('B-1', 'i1', True), ('B-2', 'i2', True), ('B-3', 'i4', False)]
    """
    rows = [{"box_set": box_set, "box": i["box"], "item_id": i["item_id"], "state": i["state"],
             "confirmed": i["state"] == "placed", "finished_at": i.get("finished_at")}
            for i in items if i.get("box") and i.get("box_set") == box_set
            and i.get("state") in ("placed", "needs_attention")]
    return sorted(rows, key=lambda r: (str(r["box"]), str(r["item_id"])))


def packing_csv(rows: list[dict[str, Any]]) -> str:
    """The packing list as CSV (RFC 4180, a header line, ``confirmed`` as yes/no).

    >>> print(packing_csv([{"box_set": 1, "box": "B-1", "item_id": "i1", "state": "placed", "confirmed": True,
    ...                     "finished_at": "t1"}]), end="")
    box_set,box,item_id,state,confirmed,finished_at
    1,B-1,i1,placed,yes,t1
    """
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=PACKING_COLUMNS, lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({**row, "confirmed": "yes" if row["confirmed"] else "no",
                         "finished_at": row["finished_at"] or ""})
    return out.getvalue()


def _when(stamp: Any) -> dt.datetime | None:
    try:
        when = dt.datetime.fromisoformat(str(stamp))
    except ValueError:
        return None
    return when if when.tzinfo else when.replace(tzinfo=dt.timezone.utc)


def event_rows(transitions: list[dict[str, Any]], actions: list[dict[str, Any]],
               items: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """One list of what happened, newest first: ``{"time", "kind", "what", "cause", "who"}``.

    - a state change (the ledger's transition): ``kind`` ``alarm`` when the cell stopped
      itself (:data:`ALARM_SOURCES`), else ``state``; ``who`` is the user whose command the
      audit log accepted for it (the ``accepted`` record of that command nearest in time, within
      :data:`ACTED_WITHIN_S`), ``the cell`` for what the cell did by itself;
    - a command the audit log recorded and that changed no state (refused, resolve, …);
    - an item that needs attention (``alarm``, from the ledger's items).

    >>> rows = event_rows(
    ...     [{"at": "2026-01-01T10:00:00.200Z", "from_name": "Idle", "to_name": "Starting", "command": "Start",
    ...       "source": "api", "reason": ""},
    ...      {"at": "2026-01-01T10:00:00.300Z", "from_name": "Starting", "to_name": "Execute", "command": None,
    ...       "source": "acting", "reason": ""},
    ...      {"at": "2026-01-01T10:05:00.000Z", "from_name": "Execute", "to_name": "Aborting", "command": "Abort",
    ...       "source": "interlock", "reason": "door opened"}],
    ...     [{"time": "2026-01-01T10:00:00.150+00:00", "user": "ann via hmi", "cmd": "start", "outcome": "accepted"},
    ...      {"time": "2026-01-01T10:01:00.000+00:00", "user": "bob via hmi", "cmd": "stop", "outcome": "refused",
    ...       "reason": "permission denied"}])
    >>> [(r["kind"], r["what"], r["who"]) for r in rows]  # doctest: +NORMALIZE_WHITESPACE
    [('alarm', 'Execute → Aborting', 'the cell (interlock)'), ('command', 'stop refused', 'bob via hmi'),
     ('state', 'Starting → Execute', 'the cell'), ('state', 'Idle → Starting', 'ann via hmi')]
    >>> rows[0]["cause"], rows[1]["cause"], rows[3]["cause"]
    ('Abort: door opened', 'permission denied', 'Start')
    """
    used: set[int] = set()
    rows = []
    for t in transitions:
        command, source = t.get("command"), str(t.get("source") or "")
        who = f"the cell ({source})" if source in ALARM_SOURCES else "the cell"
        if command:
            at = _when(t.get("at"))
            gaps = [(abs((when - at).total_seconds()), index) for index, action in enumerate(actions)
                    if index not in used and action.get("outcome") == "accepted"
                    and action.get("cmd") == str(command).lower() and at is not None
                    and (when := _when(action.get("time"))) is not None]
            gap, index = min(gaps, default=(None, -1))
            if gap is not None and gap <= ACTED_WITHIN_S:
                used.add(index)
                who = str(actions[index].get("user"))
            elif source not in ALARM_SOURCES:
                who = source or "?"  # a command from another channel (OPC UA) or before the audit's tail
        cause = ": ".join(str(p) for p in (command, t.get("reason")) if p) or "state complete"
        rows.append({"time": t.get("at"), "kind": "alarm" if source in ALARM_SOURCES else "state",
                     "what": f"{t.get('from_name')} → {t.get('to_name')}", "cause": cause, "who": who})
    for index, action in enumerate(actions):
        if index in used:
            continue
        args = action.get("args") or {}
        what = " ".join(str(p) for p in (action.get("cmd"), *args.values(), action.get("outcome")))
        rows.append({"time": action.get("time"), "kind": "command", "what": what,
                     "cause": action.get("reason") or "", "who": action.get("user")})
    for item in items or []:
        if item.get("state") == "needs_attention":
            attention = item.get("attention") or {}
            rows.append({"time": item.get("updated_at"), "kind": "alarm",
                         "what": f"item {item.get('item_id')} needs attention",
                         "cause": f"{attention.get('step') or ''}: {attention.get('reason') or ''}".strip(": "),
                         "who": "the cell", "item": item.get("item_id")})
    epoch = dt.datetime.min.replace(tzinfo=dt.timezone.utc)
    rows.sort(key=lambda r: _when(r["time"]) or epoch, reverse=True)
    return rows


def page_routes(socket: str | Path, hub: Hub, sessions: SessionStore, actions: asyncio.Semaphore,
                cookie: str) -> list[Route]:
    """The routes of the three pages, for :func:`cellctl.hmi.app.create_app`; ``actions``
    bounds the actions in flight (shared with the overview's commands)."""
    cache = Cache()
    reads = asyncio.Semaphore(MAX_READS)

    async def ask(request: dict[str, Any]) -> dict[str, Any]:
        async with actions if "on_behalf_of" in request else reads:
            return await asyncio.to_thread(_send, socket, request)

    def session_of(request: Request):
        return sessions.get(request.cookies.get(cookie))

    def page(name: str):
        async def serve(request: Request) -> Response:
            return FileResponse(str(STATIC / name), headers=_NO_STORE)
        return serve

    def items_now() -> list[dict[str, Any]] | None:
        return hub.items if hub.latest.get("connected") else None

    async def api_current(request: Request) -> Response:
        view = hub.latest
        if not view.get("connected"):
            return JSONResponse({"connected": False, "error": view.get("error")}, headers=_NO_STORE)
        newest = current_item(view, items_now()) if view.get("item") is None else None
        item_id = view.get("item") or (newest or {}).get("item_id")
        answer = {"connected": True, "working_on": view.get("item"), "step": view.get("step"),
                  "state": view.get("state"), "item": None}
        if item_id:
            # The item's record as the daemon has it now: once per change of what the overview says.
            counters = view.get("counters") or {}
            key = ("current", item_id, view.get("step"), view.get("state"), counters.get("of_items"),
                   counters.get("placed"), counters.get("rejected"), counters.get("flagged"))
            reply = await cache.get(key, lambda: ask({"cmd": "item", "item": item_id}), fresh_s=FRESH_S)
            if not reply.get("ok"):
                return _daemon_error(reply)
            answer["item"] = reply["item"]
        return JSONResponse(answer, headers=_NO_STORE)

    async def api_picture(request: Request) -> Response:
        item_id, kind = request.path_params["item"], request.path_params["kind"]
        if kind not in ("entry", "overlay") or not _valid_item(item_id):
            return _error(404, "no such picture")
        # ``v``: the recognition's time or the model's hash; a new one is a new picture, drawn
        # by the daemon once per change (it keeps the drawn ones too).
        version = request.query_params.get("v", "")[:80]
        reply = await cache.get(("picture", item_id, kind, version),
                                lambda: ask({"cmd": "picture", "item": item_id, "kind": kind}),
                                fresh_s=None if version else FRESH_S)
        if not reply.get("ok"):
            return _daemon_error(reply)
        picture = reply["picture"]
        try:
            data = base64.b64decode(picture["data"], validate=True)
        except (KeyError, TypeError, binascii.Error):
            return _error(502, "the daemon's picture is not base64")
        return Response(data, media_type="image/jpeg", headers={**_NO_STORE, "X-Item": item_id,
                                                                 "X-Pose": _pose_header(picture.get("pose"))})

    async def api_items(request: Request) -> Response:
        items = items_now()
        if items is None:
            return JSONResponse({"connected": False, "error": hub.latest.get("error"), "items": []},
                                headers=_NO_STORE)
        q = request.query_params
        state = q.get("state", "")
        if state and state not in ITEM_STATES:
            return _error(400, f"state must be one of {', '.join(ITEM_STATES)}")
        try:
            limit = min(max(int(q.get("limit", MAX_LISTED)), 1), MAX_LISTED)
        except ValueError:
            return _error(400, "limit must be a whole number")
        rows = filter_items(items, state=state, flagged=q.get("flagged") in ("1", "true", "on"),
                            text=q.get("q", "")[:100], limit=limit)
        boxes = hub.latest.get("boxes") or {}
        return JSONResponse({"connected": True, "items": rows, "of": len(items), "box_set": boxes.get("box_set"),
                             "states": ITEM_STATES}, headers=_NO_STORE)

    async def api_item(request: Request) -> Response:
        item_id = request.path_params["item"]
        if not _valid_item(item_id):
            return _error(404, f"no item {item_id!r}")
        reply = await ask({"cmd": "item", "item": item_id})
        if not reply.get("ok"):
            return _daemon_error(reply)
        return JSONResponse(reply["item"], headers=_NO_STORE)

    async def api_resolve(request: Request) -> Response:
        session = session_of(request)
        if session is None:
            return _error(401, "log in first: every action needs a login")
        if not _same_origin(request) or not sessions.valid_csrf(session, request.headers.get("x-csrf-token")):
            log.warning("panel action refused: CSRF", user=session.user)
            return _error(403, "missing or wrong CSRF token")
        body = await _json_body(request) or {}
        item, outcome, note = body.get("item"), body.get("outcome"), body.get("note")
        if not isinstance(item, str) or not _valid_item(item):
            return _error(400, "item must be an item id")
        if outcome not in ("placed", "rejected"):
            return _error(400, "outcome must be placed or rejected")
        if not isinstance(note, str) or not note.strip() or len(note) > MAX_NOTE_CHARS:
            return _error(400, f"a note of 1-{MAX_NOTE_CHARS} characters says what was found")
        reply = await ask({"cmd": "resolve_item", "item": item, "outcome": outcome, "note": note.strip(),
                           "on_behalf_of": session.user})
        if reply.get("ok"):
            return JSONResponse({"ok": True, "serial": reply.get("serial")})
        return _daemon_error(reply)

    async def packing(request: Request) -> tuple[int, list[dict[str, Any]]] | Response:
        """The box set asked for (``?box_set=N``, else the one in the rack) and its packing list,
        from the daemon's ledger now (a download is one request), or the refusal."""
        wanted = request.query_params.get("box_set")
        if wanted is not None and not wanted.isdigit():
            return _error(400, "box_set must be a whole number")
        reply = await ask({"cmd": "items", "limit": ITEMS_LIMIT})
        if not reply.get("ok"):
            return _daemon_error(reply)
        items = reply["items"]
        if wanted is None:
            status = await ask({"cmd": "status"})
            boxes = ((status.get("status") or {}).get("cycle") or {}).get("boxes") or {}
            box_set = int(boxes.get("box_set") or max((i.get("box_set") or 1 for i in items), default=1))
        else:
            box_set = int(wanted)
        return box_set, packing_list(items, box_set)

    def attachment(name: str) -> dict[str, str]:
        return {**_NO_STORE, "Content-Disposition": f'attachment; filename="{name}"'}

    async def api_packing_csv(request: Request) -> Response:
        answer = await packing(request)
        if isinstance(answer, Response):
            return answer
        box_set, rows = answer
        return Response(packing_csv(rows), media_type="text/csv; charset=utf-8",
                        headers=attachment(f"packing-list-{box_set}.csv"))

    async def api_packing_json(request: Request) -> Response:
        answer = await packing(request)
        if isinstance(answer, Response):
            return answer
        box_set, rows = answer
        return JSONResponse({"box_set": box_set, "items": rows}, headers=attachment(f"packing-list-{box_set}.json"))

    async def api_event_log(request: Request) -> Response:
        if session_of(request) is None:
            return _error(401, "log in to see the events: they name who acted")
        view = hub.latest
        counters = view.get("counters") or {}
        key = ("events", view.get("state"), len(view.get("attention") or []), counters.get("of_items"),
               counters.get("placed"), counters.get("rejected"), counters.get("flagged"))
        reply = await cache.get(key, lambda: ask({"cmd": "events", "limit": min(EVENTS_SHOWN, MAX_EVENTS)}),
                                fresh_s=FRESH_S)
        if not reply.get("ok"):
            return _daemon_error(reply)
        rows = event_rows(reply.get("transitions") or [], reply.get("actions") or [], items_now())
        return JSONResponse({"events": rows[:EVENTS_SHOWN], "attention": view.get("attention") or []},
                            headers=_NO_STORE)

    return [
        Route("/item", page("item.html")),
        Route("/items", page("items.html")),
        Route("/event-log", page("events.html")),
        Route("/api/current", api_current),
        Route("/api/picture/{item}/{kind}", api_picture),
        Route("/api/items", api_items),
        Route("/api/items/{item}", api_item),
        Route("/api/resolve", api_resolve, methods=["POST"]),
        Route("/api/packing-list.csv", api_packing_csv),
        Route("/api/packing-list.json", api_packing_json),
        Route("/api/event-log", api_event_log),
    ]


def _valid_item(item_id: str) -> bool:
    return bool(re.fullmatch(ITEM_PATTERN, item_id))


def _pose_header(pose: Any) -> str:
    if not isinstance(pose, dict):
        return ""
    return " ".join(f"{k}={float(pose[k]):.2f}" for k in ("x_mm", "y_mm", "z_mm", "theta_deg") if k in pose)


def _daemon_error(reply: dict[str, Any]) -> JSONResponse:
    return JSONResponse({"ok": False, "error": reply.get("error", "?"), "code": reply.get("code")},
                        status_code=HTTP_FOR_CODE.get(str(reply.get("code")), 500))
