"""The cell's plant-facing values, built once for MQTT and OPC UA alike.

:func:`cell_tags` maps the Controller's ``status()`` (the PackML machine's
snapshot, the cycle, the attention list) and the ledger's item counts onto
the PackML PackTags a line controller expects (OPC 30050 / ISA-TR88.00.02):

=====================  =========================================================
tag                    from
=====================  =========================================================
``state_current``      ``status()["state_current"]`` (PackML state number)
``unit_mode_current``  ``status()["unit_mode_current"]``
``processed``          items placed + rejected (``Admin.ProdProcessedCount``)
``defective``          items rejected (``Admin.ProdDefectiveCount``)
``placed``             items in a box
``attention``          items needing an operator + the operator-attention list
``stop_reason``        the cycle's last error (``Admin.StopReason``)
``cur_mach_speed``     items finished per minute over the last minute
=====================  =========================================================

>>> tags = cell_tags({"state": "Execute", "state_current": 6, "unit_mode": "Production",
...                   "unit_mode_current": 1, "attention": [{"what": "air low", "do": "open the valve"}]},
...                  {"placed": 10, "rejected": 2, "needs_attention": 1})
>>> tags["state"], tags["processed"], tags["defective"], tags["attention_count"]
('Execute', 12, 2, 2)
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

#: The version of the retained ``state`` payload (docs/plant.md).
TAGS_SCHEMA_VERSION = 1


def cell_tags(status: dict[str, Any], counts: dict[str, int], *, cur_mach_speed: float = 0.0,
              mach_speed: float = 0.0) -> dict[str, Any]:
    """The retained ``state`` payload and the OPC UA variables' values."""
    cycle = status.get("cycle") or {}
    attention = [dict(what=str(a.get("what", "")), do=str(a.get("do", "")))
                 for a in status.get("attention") or [] if isinstance(a, dict)]
    placed, rejected = int(counts.get("placed", 0)), int(counts.get("rejected", 0))
    flagged = int(counts.get("needs_attention", 0))
    return {
        "schema": TAGS_SCHEMA_VERSION,
        "state": str(status.get("state", "")),
        "state_current": int(status.get("state_current", 0)),
        "unit_mode": str(status.get("unit_mode", "")),
        "unit_mode_current": int(status.get("unit_mode_current", 0)),
        "processed": placed + rejected,
        "defective": rejected,
        "placed": placed,
        "items_total": sum(int(v) for v in counts.values()),
        "needs_attention": flagged,
        "attention_count": flagged + len(attention),
        "attention": attention,
        "stop_reason": str(cycle.get("last_error") or ""),
        "box_set": (cycle.get("boxes") or {}).get("box_set"),
        "mach_speed": float(mach_speed),
        "cur_mach_speed": float(cur_mach_speed),
    }


class SpeedMeter:
    """Items finished per minute over the last ``window_s`` (``CurMachSpeed``).

    >>> clock = iter([0.0, 30.0, 60.0]).__next__
    >>> meter = SpeedMeter(window_s=60, clock=clock)
    >>> meter.update(0), meter.update(5), meter.update(10)
    (0.0, 10.0, 10.0)
    """

    def __init__(self, *, window_s: float = 60.0, clock: Callable[[], float] = time.monotonic) -> None:
        self.window_s = window_s
        self._clock = clock
        self._samples: deque[tuple[float, int]] = deque()
        self._lock = threading.Lock()

    def update(self, processed: int) -> float:
        now = self._clock()
        with self._lock:
            self._samples.append((now, processed))
            while len(self._samples) > 2 and now - self._samples[1][0] >= self.window_s:
                self._samples.popleft()
            first_t, first_n = self._samples[0]
        span = now - first_t
        return 0.0 if span <= 0 else 60.0 * (processed - first_n) / span


class TagSource:
    """``read()`` -> :func:`cell_tags` of a Controller and its ledger, with the speed."""

    def __init__(self, status: Callable[[], dict[str, Any]], counts: Callable[[], dict[str, int]],
                 *, mach_speed: float = 0.0) -> None:
        self._status = status
        self._counts = counts
        self._meter = SpeedMeter()
        self.mach_speed = mach_speed

    def read(self) -> dict[str, Any]:
        status, counts = self._status(), self._counts()
        processed = int(counts.get("placed", 0)) + int(counts.get("rejected", 0))
        return cell_tags(status, counts, cur_mach_speed=self._meter.update(processed),
                         mach_speed=self.mach_speed)
