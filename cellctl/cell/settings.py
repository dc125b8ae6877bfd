"""The cycle's settings from the ONE cycle configuration, and box assignment.

``cellctl.config.cell.CycleConfig`` (the ``cycle:`` section of cell.yaml) is
the source; :func:`cycle_settings` derives the supervisor's
:class:`cellctl.supervisor.cycle.CycleSettings` from it, so nobody edits two.

>>> from cellctl.config.cell import CycleConfig
>>> c = cycle_settings(CycleConfig(pick_retries=2, model_station_y_mm=-900, pick_station_y_mm=0))
>>> c.model_to_pick_mm, c.max_pick_attempts, c.correction_tolerance_mm
(900.0, 3, 2.0)
>>> boxes = BoxAssigner(["box-01", "box-02"], orders={"item-b": "box-02"})
>>> boxes("item-a"), boxes("item-b"), boxes("item-a")
('box-01', 'box-02', 'box-01')
>>> boxes("item-c")
Traceback (most recent call last):
...
cellctl.errors.SupervisorError: no free box left for item item-c (2 boxes, all assigned): ship the full boxes, put empty ones in the rack, then `cellctl boxes exchange`
>>> boxes.check_free("item-a")   # it has its box
>>> boxes.exchange(); boxes.check_free("item-c"); boxes.free(), boxes("item-c")
(['box-01'], 'box-01')
"""

from __future__ import annotations

import threading
from collections.abc import Iterable

from cellctl.config.cell import CycleConfig
from cellctl.errors import ConfigError, SupervisorError
from cellctl.supervisor.cycle import CycleSettings


def cycle_settings(cycle: CycleConfig, *, grab_timeout_s: float = 5.0,
                   arrival_timeout_s: float = 5.0, index_timeout_s: float | None = None) -> CycleSettings:
    """The supervisor's settings derived from the cell's ``cycle:`` section.

    Arrival is polled with a short timeout (the worker loops; an empty belt is
    normal); the index timeout is twice the travel time at belt speed plus 5 s.
    """
    travel_mm = cycle.pick_station_y_mm - cycle.model_station_y_mm
    if travel_mm <= 0:
        raise ConfigError(f"cycle.pick_station_y_mm ({cycle.pick_station_y_mm}) must lie downstream of "
                          f"cycle.model_station_y_mm ({cycle.model_station_y_mm})")
    return CycleSettings(
        arrival_timeout_s=arrival_timeout_s,
        model_to_pick_mm=float(travel_mm),
        centre_items=cycle.centre_items_at_pick,
        index_speed_mm_s=cycle.belt_speed_mm_s,
        index_timeout_s=index_timeout_s or (2 * travel_mm / cycle.belt_speed_mm_s + 5.0),
        grab_timeout_s=grab_timeout_s,
        max_recognitions=cycle.servo_max_iterations,
        correction_tolerance_mm=cycle.servo_tolerance_mm,
        correction_tolerance_deg=cycle.servo_tolerance_deg,
        max_pick_attempts=cycle.pick_retries + 1,
        vacuum_timeout_s=cycle.vacuum_timeout_s,
        release_timeout_s=cycle.release_timeout_s,
        blow_off_s=cycle.blow_off_s,
        put_back_station=cycle.put_back_station,
    )


def box_assigner(cycle: CycleConfig, taken: Iterable[str] = ()) -> "BoxAssigner":
    """The boxes items are given: every one of ``cycle.boxes`` but the put-back station."""
    return BoxAssigner([box.name for box in cycle.boxes if box.name != cycle.put_back_station], cycle.orders,
                       taken=taken)


class BoxAssigner:
    """``box_for(item_id)``: the order list first, else the next free box in order.

    An item keeps the box it got (a retried place goes to the same box).
    """

    def __init__(self, boxes: Iterable[str], orders: dict[str, str] | None = None,
                 taken: Iterable[str] = ()) -> None:
        self.boxes = list(boxes)
        self.orders = dict(orders or {})
        unknown = sorted(set(self.orders.values()) - set(self.boxes))
        if unknown:
            raise ConfigError(f"cycle.orders: unknown box(es) {', '.join(unknown)}; boxes: {', '.join(self.boxes)}")
        self._assigned: dict[str, str] = {}
        self._taken = set(taken) | set(self.orders.values())
        self._lock = threading.Lock()

    def exchange(self, taken: Iterable[str] = ()) -> None:
        """A new box set is in the rack: every box is free again (but the ordered ones)."""
        with self._lock:
            self._assigned.clear()
            self._taken = set(taken) | set(self.orders.values())

    def free(self) -> list[str]:
        """The boxes not yet given in this set, in order."""
        with self._lock:
            return [b for b in self.boxes if b not in self._taken]

    def check_free(self, item_id: str) -> None:
        """SupervisorError unless ``item_id`` can be given a box (its own, its order's, or a
        free one); reserves nothing, so an item that is then rejected wastes no box."""
        with self._lock:
            if item_id in self._assigned or item_id in self.orders or any(b not in self._taken for b in self.boxes):
                return
        raise SupervisorError(f"no free box left for item {item_id} ({len(self.boxes)} boxes, all assigned): "
                              "ship the full boxes, put empty ones in the rack, then `cellctl boxes exchange`")

    def __call__(self, item_id: str) -> str:
        with self._lock:
            if item_id in self._assigned:
                return self._assigned[item_id]
            box = self.orders.get(item_id)
            if box is None:
                free = [b for b in self.boxes if b not in self._taken]
                if not free:
                    raise SupervisorError(f"no free box left for item {item_id} ({len(self.boxes)} boxes, all assigned): "
                                          "ship the full boxes, put empty ones in the rack, then `cellctl boxes exchange`")
                box = free[0]
            self._taken.add(box)
            self._assigned[item_id] = box
            return box
