"""``cellctl items``: list the items of the ledger.

``--json`` writes JSON Lines: one object per item on its own line, in arrival
order (the shape of :meth:`cellctl.ledger.ItemRecord.as_dict`: ``item_id``,
``state``, ``box``, ``pose`` {x_mm, y_mm, z_mm, theta_deg} or null,
``fitness``, ``found``, the photo/model paths and SHA-256 hashes, the
timestamps, and ``attention`` {step, reason, check} for items that need the
operator).  The ledger is opened read-only: listing never migrates,
recovers or locks it, so it is safe while the controller runs.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from cellctl.cli.common import console, emit_json


def items(
    ledger: Path = typer.Option(None, "--ledger", help="Ledger file (default: $CELLCTL_LEDGER or var/ledger.sqlite3)."),
    json_out: bool = typer.Option(False, "--json", help="One JSON object per item per line."),
    state: list[str] = typer.Option(None, "--state", help="Only items in this state (repeatable)."),
    limit: int = typer.Option(None, "--limit", min=1, help="Only the last N items."),
) -> None:
    """List the items: id, state, box, pose, fitness and times."""
    from cellctl.ledger import ItemState, Ledger, default_ledger_path

    wanted = None
    if state:
        names = {s.value for s in ItemState}
        bad = [s for s in state if s not in names]
        if bad:
            raise typer.BadParameter(f"unknown state {bad[0]!r}; states are {', '.join(sorted(names))}",
                                     param_hint="--state")
        wanted = state
    path = ledger or default_ledger_path()
    with Ledger.open(path, readonly=True) as book:
        records = book.items(states=wanted, limit=limit)
    if json_out:
        for record in records:
            emit_json(record.as_dict())
        return
    table = Table(title=f"{len(records)} item(s) in {path}")
    for column in ("id", "state", "box", "x,y,z mm / θ°", "fitness", "arrived", "updated", "step"):
        table.add_column(column)
    notes = []
    for r in records:
        pose = (f"{r.pose.x_mm:.1f},{r.pose.y_mm:.1f},{r.pose.z_mm:.1f} / {r.pose.theta_deg:.1f}"
                if r.pose else "-")
        step = r.current_step or ""
        if r.state is ItemState.NEEDS_ATTENTION:
            step = r.attention_step or ""
            notes.append(f"{r.item_id} ({step}): {r.attention_reason}; {r.attention_check}")
        elif r.state is ItemState.REJECTED:
            notes.append(f"{r.item_id} rejected: {r.reject_reason}")
        box = f"{r.box} (set {r.box_set})" if r.box and r.box_set else (r.box or "-")
        table.add_row(r.item_id, r.state.value, box, pose,
                      f"{r.pose.fitness:.3f}" if r.pose else "-", _short(r.arrived_at), _short(r.updated_at), step)
    console.print(table)
    for note in notes:
        console.print(note, soft_wrap=True)


def _short(stamp: str) -> str:
    """``2026-12-13T14:05:00.123Z`` -> ``2026-12-13 14:05:00`` (UTC)."""
    return stamp[:19].replace("T", " ")


def register(app: typer.Typer) -> None:
    app.command("items")(items)
