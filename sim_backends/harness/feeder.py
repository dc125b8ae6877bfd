"""Items onto the simulated belt one at a time, and their slip after the model photo."""

from __future__ import annotations

import threading
from typing import Any, Callable

import numpy as np

from cellctl.errors import CellError
from cellctl.logs import get_logger
from sim_backends.harness.processes import SimProcess

log = get_logger("sim.feeder")

ENTRY_Y_MM = -1500.0
# The next item is fed once no item on the belt is upstream of this line
# (y, world): the previous one has been indexed to the pick station.
FEED_CLEAR_Y_MM = -300.0
CLOTHS = 12


class Feeder:
    """Puts the run's items on the belt one at a time and makes them slip after
    their model photo: the next one when the previous has left the section before
    the pick station, so an index never carries a second item past the model
    station's photo-eye; after its model photo each item slips a little (a shift
    across the belt and a turn) and ``options.wrong_items`` (1-based) get another
    cloth.  ``options``: a :class:`sim_backends.run.RunOptions`."""

    def __init__(self, sim: SimProcess, options: Any, ledger_items: Callable[[], list]) -> None:
        self.sim = sim
        self.options = options
        self.ledger_items = ledger_items
        self.rng = np.random.default_rng([options.seed, 5])
        self.fed: list[dict[str, Any]] = []
        self._pending: dict[str, Any] | None = None
        self.slipped: set[str] = set()
        self.error = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cellctl-sim-run-feeder", daemon=True)

    def start(self) -> "Feeder":
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10.0)

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            try:
                self.step()
            except (OSError, ValueError, CellError) as err:  # the simulator went away, or the ledger closed
                self.error = f"feeder: {err}"
                log.warning("feeder_error", error=str(err))

    def step(self) -> None:
        truth = self.sim.truth()
        on_belt = [i for i in truth["items"] if i["state"] == "on_belt"]
        known = {i["id"] for i in truth["items"]}
        if self._pending is not None and self._pending["id"] in known:
            # The server took it, though its reply was lost (a stalled process).
            self.fed.append(self._pending)
            self._pending = None
        if (len(self.fed) < self.options.items and self._pending is None
                and not any(i["y_mm"] < FEED_CLEAR_Y_MM for i in on_belt)):
            number = len(self.fed) + 1
            cloth = (number - 1) % CLOTHS
            self._pending = {"cloth": cloth, "id": f"run-{number:02d}-cloth{cloth + 1:02d}",
                             "x_mm": -700.0 + float(self.rng.uniform(-20, 20)), "y_mm": ENTRY_Y_MM,
                             "theta_deg": float(self.rng.uniform(-15, 15)), "number": number, "slip": None}
        if self._pending is not None:
            spec = {k: self._pending[k] for k in ("cloth", "id", "x_mm", "y_mm", "theta_deg")}
            self.sim.post("/items", spec)
            self.fed.append(self._pending)
            self._pending = None
        # Slip (and the wrong-item swap) once the item's model photo is taken.
        records = self.ledger_items()
        for number, record in enumerate(records, start=1):
            if number > len(self.fed) or record.item_id in self.slipped:
                continue
            if record.state.value == "arrived":
                continue
            fed = self.fed[number - 1]
            item = next((i for i in truth["items"] if i["id"] == fed["id"]), None)
            self.slipped.add(record.item_id)
            if item is None or item["state"] != "on_belt":
                continue
            dx = float(self.rng.uniform(-1, 1)) * self.options.slip_mm
            dtheta = float(self.rng.uniform(-1, 1)) * self.options.slip_deg
            change: dict[str, Any] = {"x_mm": item["x_mm"] + dx, "theta_deg": item["theta_deg"] + dtheta}
            if number in self.options.wrong_items:
                change["cloth"] = (fed["cloth"] + CLOTHS // 2) % CLOTHS
            self.sim.post(f"/items/{fed['id']}", change)
            fed["slip"] = {"dx_mm": dx, "dtheta_deg": dtheta, "theta_at_photo_deg": item["theta_deg"]}
