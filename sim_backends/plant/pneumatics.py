"""Pneumatics: compressor and air pressure, four suction pads with vacuum, blow-off.

Register with ``plant.add("pneumatics", Pneumatics())``.  The I/O coupler
simulator writes ``compressor_on``, ``blow_off`` and ``valve_open[i]`` and
reads ``pressure_ok`` and ``vacuum_switch[i]``.

* Pressure follows a first-order lag: towards ``supply_pressure_bar`` with
  ``pressure_rise_tau_s`` while the compressor runs, towards 0 with
  ``pressure_decay_tau_s`` when it is off, and with ``pressure_drop_tau_s``
  during an ``air_pressure_drop`` fault.  The pressure switch has hysteresis
  (on above ``pressure_ok_on_bar``, off below ``pressure_ok_off_bar``).
* A pad's vacuum builds (``vacuum_build_tau_s``, 70 ms) only while its valve
  is open, the supply pressure can drive the ejector, and the pad is sealed on
  an item's top surface (:func:`pad_sealed`, pads from
  ``plant.arm.pad_positions_world()``; no arm = never sealed).  It decays when
  the valve closes (``vacuum_decay_tau_s``), faster with blow-off, and slowly
  during a ``vacuum_leak`` fault (params ``pad`` 1-4, or all pads).  Vacuum
  switches have hysteresis too.
* An item is held while at least one pad sealed on it has its vacuum switch
  on; it follows the pads; when every switch is off it is released and lands
  where it is (box, reject bin, belt or floor: ``Items.place_dropped``).
* The operator may take the held item away (:meth:`Plant.remove_item`): the
  pads then seal on nothing, their vacuum decays (``vacuum_decay_tau_s``) and
  the switches go off within about 25 ms of plant time (70 → 30 kPa).

>>> from sim_backends.plant import Plant
>>> plant = Plant(); p = plant.add("pneumatics", Pneumatics())
>>> p.compressor_on = True; plant.advance_to(3.0)
>>> p.pressure_ok, round(p.pressure_bar, 1)
(True, 5.2)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

PAD_COUNT = 4


def pad_sealed(pad_xyz, item, *, edge_margin_mm: float = 10.0, above_mm: float = 3.0, below_mm: float = 10.0) -> bool:
    """Whether a suction cup at world ``pad_xyz`` (mm) seals on ``item``'s top surface.

    The cup (about 20 mm across, hence ``edge_margin_mm``) must be inside the
    footprint and at the top surface: at most ``above_mm`` above it or pressed
    ``below_mm`` into the soft cloth.

    >>> from types import SimpleNamespace
    >>> from sim_backends.plant.items import Item
    >>> item = Item("i", SimpleNamespace(size_mm=(200, 100), thickness_mm=20), x_mm=-700, y_mm=0)
    >>> pad_sealed((-700, 30, -160), item), pad_sealed((-700, 45, -160), item), pad_sealed((-700, 0, -150), item)
    (True, False, False)
    """
    x, y, z = (float(v) for v in pad_xyz)
    gap = z - item.top_z_mm
    return item.contains_xy(x, y, margin_mm=edge_margin_mm) and -below_mm <= gap <= above_mm


def pad_positions(plant) -> np.ndarray | None:
    """(4, 3) world positions of the pads from ``plant.arm``, or None without an arm."""
    arm = getattr(plant, "arm", None)
    if arm is None or not hasattr(arm, "pad_positions_world"):
        return None
    positions = np.asarray(arm.pad_positions_world(), dtype=float)
    if positions.shape != (PAD_COUNT, 3):
        raise ValueError(f"arm.pad_positions_world() must be ({PAD_COUNT}, 3), got {positions.shape}")
    return positions


def _lag(value: float, target: float, tau_s: float, dt_s: float) -> float:
    return target + (value - target) * math.exp(-dt_s / tau_s)


@dataclass
class Pneumatics:
    supply_pressure_bar: float = 6.0
    pressure_rise_tau_s: float = 1.5
    pressure_decay_tau_s: float = 60.0
    pressure_drop_tau_s: float = 0.5
    pressure_ok_on_bar: float = 4.5
    pressure_ok_off_bar: float = 4.0
    ejector_min_pressure_bar: float = 3.0
    max_vacuum_kpa: float = 70.0
    vacuum_build_tau_s: float = 0.07
    vacuum_decay_tau_s: float = 0.03
    blow_off_tau_s: float = 0.005
    leak_tau_s: float = 0.2
    vacuum_on_kpa: float = 40.0
    vacuum_off_kpa: float = 30.0
    pressure_bar: float = 0.0
    seal_check: Callable = pad_sealed
    # commands (coils of the I/O coupler)
    compressor_on: bool = False
    blow_off: bool = False
    valve_open: list[bool] = field(default_factory=lambda: [False] * PAD_COUNT)
    # state
    pressure_ok: bool = False
    vacuum_kpa: list[float] = field(default_factory=lambda: [0.0] * PAD_COUNT)
    vacuum_switch: list[bool] = field(default_factory=lambda: [False] * PAD_COUNT)
    sealed: list[bool] = field(default_factory=lambda: [False] * PAD_COUNT)
    held_item: object | None = None
    _held_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # item (x, y, θ) relative to the pad centroid

    def step(self, dt_s: float, plant) -> None:
        faults = getattr(plant, "faults", None)
        drop = faults is not None and faults.active("air_pressure_drop") is not None
        if drop:
            self.pressure_bar = _lag(self.pressure_bar, 0.0, self.pressure_drop_tau_s, dt_s)
        elif self.compressor_on:
            self.pressure_bar = _lag(self.pressure_bar, self.supply_pressure_bar, self.pressure_rise_tau_s, dt_s)
        else:
            self.pressure_bar = _lag(self.pressure_bar, 0.0, self.pressure_decay_tau_s, dt_s)
        if self.pressure_bar >= self.pressure_ok_on_bar:
            self.pressure_ok = True
        elif self.pressure_bar < self.pressure_ok_off_bar:
            self.pressure_ok = False

        pads = pad_positions(plant)
        items = getattr(plant, "items", None)
        if self.held_item is not None and getattr(self.held_item, "state", "held") != "held":
            self.held_item = None  # taken out of the pads by the operator
        if self.held_item is not None and pads is not None:
            self._follow(self.held_item, pads)
        # One snapshot of the candidate items per step (the plant steps every 1 ms).
        candidates = [] if items is None or pads is None else items.on_belt()
        sealed_on = [self._sealed_item(pads, i, candidates) for i in range(PAD_COUNT)]
        self.sealed = [item is not None for item in sealed_on]
        drive = min(1.0, self.pressure_bar / self.supply_pressure_bar) if self.pressure_bar >= self.ejector_min_pressure_bar else 0.0
        any_leak = faults is not None and faults.active("vacuum_leak") is not None
        for i in range(PAD_COUNT):
            leak = any_leak and (
                faults.active("vacuum_leak", pad=i + 1) is not None or faults.active("vacuum_leak", pad="all") is not None
            )
            if self.blow_off:
                self.vacuum_kpa[i] = _lag(self.vacuum_kpa[i], 0.0, self.blow_off_tau_s, dt_s)
            elif self.valve_open[i] and self.sealed[i] and drive > 0 and not leak:
                self.vacuum_kpa[i] = _lag(self.vacuum_kpa[i], self.max_vacuum_kpa * drive, self.vacuum_build_tau_s, dt_s)
            elif self.vacuum_kpa[i] != 0.0:
                tau = self.leak_tau_s if (leak and self.valve_open[i]) else self.vacuum_decay_tau_s
                self.vacuum_kpa[i] = _lag(self.vacuum_kpa[i], 0.0, tau, dt_s)
                if self.vacuum_kpa[i] < 1e-6:
                    self.vacuum_kpa[i] = 0.0
            if self.vacuum_kpa[i] >= self.vacuum_on_kpa:
                self.vacuum_switch[i] = True
            elif self.vacuum_kpa[i] < self.vacuum_off_kpa:
                self.vacuum_switch[i] = False

        if self.held_item is None and pads is not None and items is not None:
            for i in range(PAD_COUNT):
                item = sealed_on[i]
                if item is not None and self.vacuum_switch[i] and item.state == "on_belt":
                    self._grab(item, pads)
                    break
        elif self.held_item is not None and not any(self.vacuum_switch):
            item, self.held_item = self.held_item, None
            if items is not None:
                items.place_dropped(item, item.x_mm, item.y_mm)

    def forget(self, item) -> None:
        """``item`` was taken out of the pads (not released): nothing is held now."""
        if self.held_item is item:
            self.held_item = None

    def _sealed_item(self, pads, i: int, candidates):
        if pads is None:
            return None
        if self.held_item is not None:
            return self.held_item if self.seal_check(pads[i], self.held_item) else None
        for item in candidates:
            if self.seal_check(pads[i], item):
                return item
        return None

    def _grab(self, item, pads: np.ndarray) -> None:
        cx, cy = pads[:, 0].mean(), pads[:, 1].mean()
        self._held_offset = (item.x_mm - cx, item.y_mm - cy, item.theta_deg - _pads_heading_deg(pads))
        self.held_item = item
        # Ground truth of the grab for `sim run`: where the pads met the item.
        item.grab = {"pads_centre_mm": [float(cx), float(cy), float(pads[:, 2].mean())],
                     "pads_heading_deg": _pads_heading_deg(pads), "item_mm_deg": [item.x_mm, item.y_mm, item.theta_deg]}
        item.set_state("held")

    def _follow(self, item, pads: np.ndarray) -> None:
        cx, cy = pads[:, 0].mean(), pads[:, 1].mean()
        turn = _pads_heading_deg(pads) + self._held_offset[2] - item.theta_deg
        c, s = math.cos(math.radians(turn)), math.sin(math.radians(turn))
        dx, dy = self._held_offset[0], self._held_offset[1]
        # The offset turns with the pad pattern (held rigidly by the cups).
        self._held_offset = (c * dx - s * dy, s * dx + c * dy, self._held_offset[2])
        item.x_mm, item.y_mm = cx + self._held_offset[0], cy + self._held_offset[1]
        item.theta_deg += turn
        item.z_mm = float(pads[:, 2].mean()) - item.thickness_mm


def _pads_heading_deg(pads: np.ndarray) -> float:
    """Heading of the pad pattern: direction from pad 1 to pad 2 in the world xy plane."""
    d = pads[1] - pads[0]
    return math.degrees(math.atan2(d[1], d[0]))
