"""``cellctl items``: list the items of the ledger.

By default the running daemon is asked (the control API's ``items`` request,
open to every ``cellctl-view`` member): it lists the ledger it owns, so a
viewer needs no access to the file.  ``--ledger PATH`` reads a ledger file
instead (opened read-only: listing never migrates, recovers or locks it, so
it is safe while the controller runs).

``--json`` writes JSON Lines: one object per item on its own line, in arrival
order (the shape of :meth:`cellctl.ledger.ItemRecord.as_dict`: ``item_id``,
``state``, ``box``, ``pose`` {x_mm, y_mm, z_mm, theta_deg} or null,
``fitness``, ``found``, the photo/model paths and SHA-256 hashes, the
timestamps, and ``attention`` {step, reason, check} for items that need the
operator).  The table wraps long ids and states instead of cutting them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.table import Table

from cellctl.cli.common import console, emit_json, folding_table

# The control API's bound on one items request (cellctl.daemon.protocol.ItemsRequest).
MAX_DAEMON_ITEMS = 10_000


def items(
    ledger: Path = typer.Option(None, "--ledger", help="Read this ledger file instead of asking the daemon."),
    json_out: bool = typer.Option(False, "--json", help="One JSON object per item per line."),
    state: list[str] = typer.Option(None, "--state", help="Only items in this state (repeatable)."),
    limit: int = typer.Option(None, "--limit", min=1, max=MAX_DAEMON_ITEMS, help="Only the last N items."),
    socket: str = typer.Option(None, "--socket", help=escape(
        "Control socket [env CELLCTL_SOCKET; default /run/cellctl/control.sock].")),
) -> None:
    """List the items: id, state, box, pose, fitness and times (from the daemon, or --ledger PATH)."""
    from cellctl.errors import InputError
    from cellctl.ledger import ItemState

    wanted = None
    if state:
        names = {s.value for s in ItemState}
        bad = [s for s in state if s not in names]
        if bad:
            raise InputError(f"items: --state: unknown state {bad[0]!r}; states are {', '.join(sorted(names))}")
        wanted = set(state)
    if ledger is not None and socket is not None:
        raise InputError("items: give --ledger PATH or --socket PATH, not both")
    if ledger is not None:
        records, source = _from_file(ledger, wanted, limit), str(ledger)
    else:
        records, source = _from_daemon(socket, wanted, limit)
    if json_out:
        for record in records:
            emit_json(record)
        return
    console.print(_table(records, source))
    for note in _notes(records):
        console.print(note, markup=False)  # wrapped at the width, never cut


def _from_file(path: Path, wanted: set[str] | None, limit: int | None) -> list[dict[str, Any]]:
    from cellctl.ledger import Ledger

    with Ledger.open(path, readonly=True) as book:
        return [r.as_dict() for r in book.items(states=sorted(wanted) if wanted else None, limit=limit)]


def _from_daemon(socket: str | None, wanted: set[str] | None, limit: int | None) -> tuple[list[dict[str, Any]], str]:
    from cellctl.daemon.client import ControlClient, socket_path

    path = socket_path(socket)
    # A state filter is applied here: ask for as many as the API gives, then keep the last ``limit``.
    asked = MAX_DAEMON_ITEMS if wanted else (limit or 100)
    with ControlClient(path) as client:
        records = client.call({"cmd": "items", "limit": asked})["items"]
    if wanted:
        records = [r for r in records if r.get("state") in wanted]
        if limit:
            records = records[-limit:]
    return records, f"the daemon at {path}"


def _table(records: list[dict[str, Any]], source: str) -> Table:
    table = folding_table(escape(f"{len(records)} item(s) from {source}"),
                          ("id", "state", "box", "x,y,z mm / θ°", "fitness", "arrived", "updated", "step"))
    for r in records:
        pose = r.get("pose")
        where = (f"{pose['x_mm']:.1f},{pose['y_mm']:.1f},{pose['z_mm']:.1f} / {pose['theta_deg']:.1f}"
                 if pose else "-")
        attention = r.get("attention") or {}
        step = attention.get("step") or r.get("current_step") or ""
        box = f"{r['box']} (set {r['box_set']})" if r.get("box") and r.get("box_set") else (r.get("box") or "-")
        fitness = f"{r['fitness']:.3f}" if r.get("fitness") is not None else "-"
        table.add_row(*(escape(str(v)) for v in (r["item_id"], r["state"], box, where, fitness,
                                                 _short(r.get("arrived_at")), _short(r.get("updated_at")), step)))
    return table


def _notes(records: list[dict[str, Any]]) -> list[str]:
    notes = []
    for r in records:
        attention = r.get("attention") or {}
        if r.get("state") == "needs_attention":
            notes.append(f"{r['item_id']} ({attention.get('step') or ''}): {attention.get('reason')}; "
                         f"{attention.get('check')}")
        elif r.get("state") == "rejected":
            notes.append(f"{r['item_id']} rejected: {r.get('reject_reason')}")
    return notes


def _short(stamp: str | None) -> str:
    """``2026-12-13T14:05:00.123Z`` -> ``2026-12-13 14:05:00`` (UTC)."""
    return (stamp or "")[:19].replace("T", " ")


def register(app: typer.Typer) -> None:
    app.command("items")(items)
