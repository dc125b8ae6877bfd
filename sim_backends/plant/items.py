"""The items in the cell: where each one is and what holds it.

An item keeps a plain reference to its scene item (``sim_backends.scene.Item``,
the renderer's object); only ``size_mm`` and ``thickness_mm`` are read from
it, so any object with those two attributes works.  ``size_mm`` is either one
number (a square) or (length along the item's x, width along its y).

Poses are in the world frame Σ_W (mm, and θ in degrees about the belt normal,
world z).  States: ``on_belt`` / ``held`` (by the pads) / ``in_box`` (with
``box``) / ``in_reject`` / ``fallen`` / ``removed_by_operator`` (taken
away by hand, :meth:`Items.remove_by_operator`; it keeps its last pose).

>>> from types import SimpleNamespace
>>> items = Items()
>>> item = items.load(SimpleNamespace(size_mm=(200.0, 100.0), thickness_mm=10.0), y_mm=-1500.0)
>>> item.id, item.state, item.top_z_mm
('item-0001', 'on_belt', -170.0)
>>> item.footprint_half_extent_y_mm()
50.0
>>> item.contains_xy(-700.0 + 99.0, -1500.0)
True
>>> items.place_dropped(item, -250.0 + 170.0, 370.0)     # over box 1
'in_box'
>>> item.box
1
"""

from __future__ import annotations

import itertools
import math
import threading
from dataclasses import dataclass, field
from typing import Any

# World geometry defaults (docs/protocols.md; the lead's cell config overrides).
BELT_SURFACE_Z_MM = -180.0
BELT_CENTRE_X_MM = -700.0
BELT_WIDTH_MM = 500.0
BELT_START_Y_MM = -1600.0  # loading end, before the entry photo-eye at -1400
BELT_END_Y_MM = 500.0  # the belt-end photo-eye sits at the end of the belt


def box_centre_mm(index: int) -> tuple[float, float, float]:
    """World centre of box ``index`` (0..11) of the rack beside the belt."""
    # Rows at y = 370 + 230·row: the arm's reach and the rack keep-out of config/arm.yaml
    # (600 + 230·row put row 2 beyond the 950 mm reach, docs/kinematics.md).
    return (-250.0 + 170.0 * (index % 4), 370.0 + 230.0 * (index // 4), -300.0)


BOX_OPENING_MM = (150.0, 200.0)  # x, y
BOX_COUNT = 12
REJECT_CENTRE_MM = (-700.0, 800.0, -400.0)
REJECT_OPENING_MM = (500.0, 300.0)

REMOVED_BY_OPERATOR = "removed_by_operator"
STATES = ("on_belt", "held", "in_box", "in_reject", "fallen", REMOVED_BY_OPERATOR)
# No item leaves these (nothing picks from a box or the reject bin): the plant's
# per-step lookups skip them, so a step costs O(items on the belt), not O(items ever fed).
FINAL_STATES = frozenset({"in_box", "in_reject", "fallen", REMOVED_BY_OPERATOR})


@dataclass
class Item:
    id: str
    scene_item: Any
    x_mm: float
    y_mm: float
    theta_deg: float = 0.0
    z_mm: float = BELT_SURFACE_Z_MM  # bottom surface
    state: str = "on_belt"
    box: int | None = None
    history: list[str] = field(default_factory=list)
    cloth: int | None = None  # index into Table 1, when known (ground truth for `sim run`)
    grab: dict | None = None  # where the pads met the item (set by the pneumatics)
    model_view: dict | None = None  # its pose at its first model photo (set by the frame server)

    @property
    def size_xy_mm(self) -> tuple[float, float]:
        size = self.scene_item.size_mm
        if isinstance(size, (int, float)):
            return float(size), float(size)
        return float(size[0]), float(size[1])

    @property
    def thickness_mm(self) -> float:
        return float(self.scene_item.thickness_mm)

    @property
    def top_z_mm(self) -> float:
        return self.z_mm + self.thickness_mm

    def footprint_half_extent_y_mm(self) -> float:
        """Half extent along world y of the rotated rectangle (for the photo-eye beams)."""
        length, width = self.size_xy_mm
        t = math.radians(self.theta_deg)
        return (abs(length * math.sin(t)) + abs(width * math.cos(t))) / 2

    def contains_xy(self, x_mm: float, y_mm: float, margin_mm: float = 0.0) -> bool:
        """Whether a world point lies on the item's footprint (shrunk by ``margin_mm``)."""
        t = math.radians(self.theta_deg)
        dx, dy = x_mm - self.x_mm, y_mm - self.y_mm
        u = dx * math.cos(t) + dy * math.sin(t)  # item x
        v = -dx * math.sin(t) + dy * math.cos(t)  # item y
        length, width = self.size_xy_mm
        return abs(u) <= length / 2 - margin_mm and abs(v) <= width / 2 - margin_mm

    def set_state(self, state: str, box: int | None = None) -> None:
        if state not in STATES:
            raise ValueError(f"unknown item state {state!r}; allowed: {', '.join(STATES)}")
        self.state, self.box = state, box
        self.history.append(state if box is None else f"{state}({box})")


class Items:
    """All items, thread-safe for adding; the plant steps them under ``plant.lock``."""

    def __init__(self) -> None:
        self._items: dict[str, Item] = {}
        self._live: dict[str, Item] = {}  # not (yet known to be) in a final state
        self._ids = itertools.count(1)
        self._lock = threading.Lock()

    def load(self, scene_item: Any, *, x_mm: float = BELT_CENTRE_X_MM, y_mm: float = BELT_START_Y_MM,
             theta_deg: float = 0.0, item_id: str | None = None) -> Item:
        """Put an item on the belt at (x, y, θ)."""
        with self._lock:
            item_id = item_id or f"item-{next(self._ids):04d}"
            if item_id in self._items:
                raise ValueError(f"item id {item_id!r} already in the cell")
            item = Item(item_id, scene_item, float(x_mm), float(y_mm), float(theta_deg))
            item.history.append("on_belt")
            self._items[item_id] = item
            self._live[item_id] = item
            return item

    def _snapshot(self) -> list[Item]:
        # load() may run in a test or CLI thread while the plant thread steps.
        with self._lock:
            return list(self._items.values())

    def __iter__(self):
        return iter(self._snapshot())

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, item_id: str) -> Item:
        return self._items[item_id]

    def _live_snapshot(self) -> list[Item]:
        with self._lock:
            for item_id in [k for k, i in self._live.items() if i.state in FINAL_STATES]:
                del self._live[item_id]
            return list(self._live.values())

    def on_belt(self) -> list[Item]:
        return [i for i in self._live_snapshot() if i.state == "on_belt"]

    def held(self) -> list[Item]:
        return [i for i in self._live_snapshot() if i.state == "held"]

    def remove_by_operator(self, item_id: str) -> str:
        """Mark ``item_id`` as taken away by the operator; returns its previous state.

        Removing it again changes nothing (a retried request).  Call through
        :meth:`Plant.remove_item`, which also lets the pads go of a held item.

        >>> from types import SimpleNamespace
        >>> items = Items(); item = items.load(SimpleNamespace(size_mm=100.0, thickness_mm=5.0))
        >>> items.remove_by_operator(item.id), item.state, item.history
        ('on_belt', 'removed_by_operator', ['on_belt', 'removed_by_operator'])
        >>> items.remove_by_operator(item.id), len(item.history), items.on_belt()
        ('removed_by_operator', 2, [])
        """
        item = self._items[item_id]
        previous = item.state
        if previous != REMOVED_BY_OPERATOR:
            item.set_state(REMOVED_BY_OPERATOR)
        return previous

    def place_dropped(self, item: Item, x_mm: float, y_mm: float) -> str:
        """Decide where a released item lands and set its state; returns the state."""
        item.x_mm, item.y_mm = x_mm, y_mm
        for index in range(BOX_COUNT):
            cx, cy, cz = box_centre_mm(index)
            if abs(x_mm - cx) <= BOX_OPENING_MM[0] / 2 and abs(y_mm - cy) <= BOX_OPENING_MM[1] / 2:
                item.z_mm = cz
                item.set_state("in_box", index)
                return item.state
        rx, ry, rz = REJECT_CENTRE_MM
        if abs(x_mm - rx) <= REJECT_OPENING_MM[0] / 2 and abs(y_mm - ry) <= REJECT_OPENING_MM[1] / 2:
            item.z_mm = rz
            item.set_state("in_reject")
            return item.state
        if abs(x_mm - BELT_CENTRE_X_MM) <= BELT_WIDTH_MM / 2 and BELT_START_Y_MM <= y_mm <= BELT_END_Y_MM:
            item.z_mm = BELT_SURFACE_Z_MM
            item.set_state("on_belt")
            return item.state
        item.set_state("fallen")
        return item.state

    def step(self, dt_s: float, plant) -> None:  # items are moved by the belt and the pads
        return None
