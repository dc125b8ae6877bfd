"""What the ledger hands out: frozen records of items, steps and recognitions.

The records are read from the rows of ``items``, ``steps`` and
``recognitions`` (:mod:`cellctl.ledger.schema`); they never write.
:meth:`ItemRecord.as_dict` is the JSON shape of ``cellctl items --json``.

>>> pose = RecognitionRecord(1, 1.5, -2.0, 683.0, 12.0, 0.91, True, 40.0, "2026-01-01T00:00:00.000Z")
>>> record = ItemRecord("item-1", ItemState.HELD, "t0", "t1", None, None, None, None, None, None, None,
...                     None, None, None, current_step=None, pose=pose)
>>> data = record.as_dict()
>>> data["state"], data["pose"], data["fitness"], data["attention"]
('held', {'x_mm': 1.5, 'y_mm': -2.0, 'z_mm': 683.0, 'theta_deg': 12.0}, 0.91, None)
"""

from __future__ import annotations

import sqlite3
from dataclasses import asdict, dataclass
from typing import Any

from cellctl.ledger.lifecycle import ItemState


@dataclass(frozen=True)
class RecognitionRecord:
    """One recognition of an item (one iteration of the approach loop)."""

    iteration: int
    x_mm: float
    y_mm: float
    z_mm: float
    theta_deg: float
    fitness: float
    found: bool
    elapsed_ms: float | None
    recognized_at: str


@dataclass(frozen=True)
class StepRecord:
    """One attempt of a physical step; ``finished_at`` is None while it is open."""

    item_id: str
    step: str
    attempt: int
    started_at: str
    finished_at: str | None
    outcome: str | None
    detail: str


@dataclass(frozen=True)
class ItemRecord:
    """One item as the ledger knows it now."""

    item_id: str
    state: ItemState
    arrived_at: str
    updated_at: str
    finished_at: str | None
    photo_path: str | None
    photo_sha256: str | None
    model_path: str | None
    model_sha256: str | None
    box: str | None
    reject_reason: str | None
    attention_step: str | None
    attention_reason: str | None
    attention_check: str | None
    #: The open step, if any.
    current_step: str | None
    #: The latest recognition, if any.
    pose: RecognitionRecord | None
    #: The box set ``box`` belongs to (``cellctl boxes exchange`` starts a new one).
    box_set: int | None = None

    def as_dict(self) -> dict[str, Any]:
        """The JSON shape of ``cellctl items --json`` (one object per item)."""
        data = asdict(self)
        data["state"] = self.state.value
        pose = data.pop("pose")
        data["pose"] = (
            {k: pose[k] for k in ("x_mm", "y_mm", "z_mm", "theta_deg")} if pose is not None else None
        )
        data["fitness"] = pose["fitness"] if pose is not None else None
        data["found"] = pose["found"] if pose is not None else None
        data["recognized_at"] = pose["recognized_at"] if pose is not None else None
        attention = {k: data.pop(f"attention_{k}") for k in ("step", "reason", "check")}
        data["attention"] = attention if self.state is ItemState.NEEDS_ATTENTION else None
        return data


def step_from_row(row: sqlite3.Row) -> StepRecord:
    """A row of ``steps`` as a :class:`StepRecord`."""
    return StepRecord(row["item_id"], row["step"], row["attempt"], row["started_at"], row["finished_at"],
                      row["outcome"], row["detail"])


def recognition_from_row(row: sqlite3.Row) -> RecognitionRecord:
    """A row of ``recognitions`` as a :class:`RecognitionRecord`."""
    return RecognitionRecord(row["iteration"], row["x_mm"], row["y_mm"], row["z_mm"], row["theta_deg"],
                       row["fitness"], bool(row["found"]), row["elapsed_ms"], row["recognized_at"])
