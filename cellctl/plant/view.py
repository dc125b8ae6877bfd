"""The plant view: every cell's retained topics on one broker.

Each cell's publisher (:mod:`cellctl.plant.mqtt`) keeps ``status``, ``state``,
``counters`` and ``attention`` retained under ``cellctl/<site>/<cell>/``; a new
subscriber gets them at once after its SUBACK.  :func:`read_plant` subscribes,
collects what arrives until the broker has been quiet for ``quiet_s`` (or
``wait_s`` passed) and returns one :class:`CellView` per cell, sorted by site
and cell.  The broker is the plant's only shared part: nothing else is asked.

>>> cell = CellView("hall-2", "cell-4")
>>> cell.take("state", b'{"state": "Execute", "state_current": 6}')
>>> cell.take("status", b"online")
>>> cell.take("counters", b"not json")
>>> cell.as_dict()["state"]["state"], cell.status, cell.problems
('Execute', 'online', ['counters: not JSON'])
"""

from __future__ import annotations

import json
import threading
import time
import uuid
from dataclasses import dataclass, field
from typing import Any

from cellctl.plant.errors import PlantError
from cellctl.plant.mqtt import make_client
from cellctl.plant.settings import BrokerLink

RETAINED = ("status", "state", "counters", "attention")
#: A retained payload larger than this is not read (a foreign publisher's).
MAX_PAYLOAD = 64 * 1024


@dataclass
class CellView:
    site: str
    cell: str
    status: str = "unknown"
    state: dict[str, Any] = field(default_factory=dict)
    counters: dict[str, Any] = field(default_factory=dict)
    attention: dict[str, Any] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    def take(self, kind: str, payload: bytes) -> None:
        if len(payload) > MAX_PAYLOAD:
            self.problems.append(f"{kind}: {len(payload)} bytes, not read")
            return
        if kind == "status":
            self.status = payload.decode("utf-8", "replace")[:32]
            return
        try:
            value = json.loads(payload)
        except (UnicodeDecodeError, ValueError):
            self.problems.append(f"{kind}: not JSON")
            return
        if not isinstance(value, dict):
            self.problems.append(f"{kind}: not a JSON object")
            return
        setattr(self, kind, value)

    def as_dict(self) -> dict[str, Any]:
        return {"site": self.site, "cell": self.cell, "status": self.status, "state": self.state,
                "counters": self.counters, "attention": self.attention, "problems": self.problems}


def read_plant(link: BrokerLink, *, site: str = "+", wait_s: float = 3.0, quiet_s: float = 0.3) -> list[CellView]:
    """Every cell's retained state on the broker of ``link`` (``site``: one site or ``+``)."""
    client = make_client(link, f"cellctl-plant-view-{uuid.uuid4().hex[:8]}")
    cells: dict[tuple[str, str], CellView] = {}
    lock = threading.Lock()
    subscribed = threading.Event()
    refused: list[str] = []
    last = [time.monotonic()]

    def on_connect(client: Any, _u: Any, _f: Any, reason_code: Any, _p: Any) -> None:
        if reason_code.is_failure:
            refused.append(str(reason_code))
            subscribed.set()
            return
        client.subscribe([(f"cellctl/{site}/+/{kind}", 1) for kind in RETAINED])

    def on_subscribe(_c: Any, _u: Any, _mid: Any, _codes: Any, _p: Any) -> None:
        last[0] = time.monotonic()
        subscribed.set()

    def on_message(_c: Any, _u: Any, message: Any) -> None:
        parts = message.topic.split("/")
        if not message.retain or len(parts) != 4 or parts[3] not in RETAINED:
            return
        with lock:
            view = cells.setdefault((parts[1], parts[2]), CellView(parts[1], parts[2]))
            view.take(parts[3], message.payload)
            last[0] = time.monotonic()

    client.on_connect, client.on_subscribe, client.on_message = on_connect, on_subscribe, on_message
    try:
        client.connect(link.host, link.port, keepalive=link.keepalive_s)
    except (OSError, ValueError) as err:
        raise PlantError(f"broker {link.url}: unreachable ({getattr(err, 'strerror', None) or err})") from err
    client.loop_start()
    try:
        if not subscribed.wait(wait_s):
            raise PlantError(f"broker {link.url}: no answer within {wait_s:g} s")
        if refused:
            raise PlantError(f"broker {link.url} refused the connection: {refused[0]}")
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline and time.monotonic() - last[0] < quiet_s:
            time.sleep(0.02)
    finally:
        client.disconnect()
        client.loop_stop()
    with lock:
        return [cells[key] for key in sorted(cells)]
