"""``cellctl sim run``: the whole cell in simulation, N items through.

1. The simulated devices start in a SUBPROCESS (``cellctl sim serve`` on a
   copy of the config with an empty ``sim.items`` and the run's seed and
   illuminance), so the plant and the controller do not share one GIL; its
   JSON line gives the URLs.
2. The cell (:func:`cellctl.cell.build.build_cell`, as the daemon builds it)
   runs in this process on the real-protocol drivers pointed at those URLs:
   Modbus TCP (conveyor, I/O), CANopen over SLCAN on a pty (servo), HTTP
   (cameras).  Production mode, Reset, Start.
3. A feeder puts the N items (the 12 cloths of Table 1 in turn) on the belt
   at the entry, one at a time: the next one when the previous has left the
   section before the pick station, so an index never carries a second item
   past the model station's photo-eye.  After its model photo, each item
   slips a little on the belt (a shift across the belt and a turn, like a bag
   on a real belt), so the recognition at the pick station has a correction
   to find.  ``wrong_items`` swaps the cloth of those items (1-based) after
   the model photo: a wrong item on the belt, to be rejected.
4. Until N items are final in the ledger (placed / rejected /
   needs_attention) and the plant has settled (no item left on the belt or
   in the pads); then the controller stops and the simulator is terminated.

The plant's ground truth comes from the frame server's read-only
``GET /truth`` (every item's pose, state and box; where the pads met each
item; each item's pose at its first model photo).  Pick error of an item:
the pad centre against the TRUE Σ_M origin at the grab (the surface point
the model photo shows at the model's ``origin_px``, carried with the item,
``sim_backends.scene.truth``), in mm, and the hand's x axis against Σ_M's
x axis, in degrees modulo 180° (the pad square and the drop are the same
turned by a half turn).
"""

from __future__ import annotations

import json
import math
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from cellctl.config.cell import load_cell_config
from cellctl.errors import ConfigError
from cellctl.ledger import ItemState
from cellctl.logs import get_logger
from sim_backends.harness.configs import RELAXED_TIMEOUTS, daemon_config, run_config
from sim_backends.harness.feeder import CLOTHS, ENTRY_Y_MM, FEED_CLEAR_Y_MM, Feeder
from sim_backends.harness.processes import SimProcess, die_with_parent
from sim_backends.harness.report import PAD_HEADING_AT_ZERO_DEG, TruthGeometry, iso_s, plant_box_index, wrap_deg, wrap_half

#: Importable here for the callers of ``sim run``'s pieces (the soak, bench/, the daemon tests).
__all__ = ["CLOTHS", "ENTRY_Y_MM", "FEED_CLEAR_Y_MM", "RELAXED_TIMEOUTS", "Feeder", "ItemReport", "RunOptions",
           "RunReport", "SimProcess", "daemon_config", "die_with_parent", "run_config", "run_simulation"]

log = get_logger("sim.run")

@dataclass
class RunOptions:
    config: Path = Path("config/cell.sim.yaml")
    items: int = 12
    seed: int = 0
    speed: float = 1.0
    lux: float | None = None
    out: Path | None = None
    wrong_items: tuple[int, ...] = ()
    slip_mm: float = 15.0
    slip_deg: float = 8.0
    timeout_s: float | None = None  # real seconds; default from N and K
    serve_timeout_s: float = 120.0
    relaxed_timeouts: bool = True
    # Fraction of the arm's speed limits (accelerations by its square): at full
    # speed a stalled servo cycle on a loaded machine trips the following error.
    speed_fraction: float = 0.5


@dataclass
class ItemReport:
    number: int
    plant_id: str
    cloth: int
    ledger_id: str | None
    expected: str  # "box" or "reject"
    ledger_state: str | None
    ledger_box: str | None
    reject_reason: str | None
    plant_state: str
    plant_box: int | None
    placed_in_own_box: bool
    recognized_world: list[float] | None  # x, y (mm), yaw (deg) of the pick
    truth_world: list[float] | None  # item centre x, y at the grab, turn since the photo
    pick_error_mm: float | None
    pick_theta_error_deg: float | None
    cycle_time_plant_s: float | None
    overhead_s: float | None
    recognition_s: float | None
    planning_s: float | None
    recognitions: int

    @property
    def ok(self) -> bool:
        if self.expected == "reject":
            return self.ledger_state == "rejected" and self.plant_state in ("in_reject",)
        return self.placed_in_own_box


@dataclass
class RunReport:
    items: list[ItemReport] = field(default_factory=list)
    plant_time_s: float = 0.0
    real_time_s: float = 0.0
    speed: float = 1.0
    lux: float = 0.0
    ledger: str = ""
    error: str = ""
    extra_ledger_records: int = 0

    def summary(self) -> dict[str, Any]:
        errors = [i.pick_error_mm for i in self.items if i.pick_error_mm is not None]
        thetas = [abs(i.pick_theta_error_deg) for i in self.items if i.pick_theta_error_deg is not None]
        overheads = [i.overhead_s for i in self.items if i.overhead_s is not None]
        boxes = [i.plant_box for i in self.items if i.plant_state == "in_box"]
        finished = [i for i in self.items if i.ledger_state in ("placed", "rejected", "needs_attention")]
        return {
            "items": len(self.items),
            "placed_correctly": sum(1 for i in self.items if i.placed_in_own_box),
            "rejected": sum(1 for i in self.items if i.ledger_state == "rejected"),
            "rejected_correctly": sum(1 for i in self.items if i.expected == "reject" and i.ok),
            "needs_attention": sum(1 for i in self.items if i.ledger_state == "needs_attention"),
            "lost": sum(1 for i in self.items if i.plant_state in ("fallen", "held") or i.ledger_id is None
                        or (i.plant_state == "on_belt" and i.ledger_state in ("placed", "rejected"))),
            # Two items in one box, or ledger records that no fed item explains (a double arrival).
            "duplicated": len(boxes) - len(set(boxes)) + self.extra_ledger_records,
            "all_where_they_belong": bool(self.items) and all(i.ok for i in self.items) and not self.error,
            "max_pick_error_mm": round(max(errors), 2) if errors else None,
            "max_pick_theta_error_deg": round(max(thetas), 2) if thetas else None,
            "items_per_hour_plant": round(len(finished) / self.plant_time_s * 3600, 1) if self.plant_time_s > 0 else 0.0,
            "plant_time_s": round(self.plant_time_s, 1),
            "real_time_s": round(self.real_time_s, 1),
            "mean_overhead_s": round(float(np.mean(overheads)), 3) if overheads else None,
            "speed": self.speed,
            "lux": self.lux,
            "ledger": self.ledger,
            "error": self.error,
        }


# -- the run ---------------------------------------------------------------------


def run_simulation(options: RunOptions, progress: Callable[[int, int, str], None] | None = None,
                   during: Callable[[Any, SimProcess], None] | None = None) -> RunReport:
    """Run N items through the simulated cell; see the module docstring.

    ``progress(done, total, text)`` is called as items finish; ``during(controller,
    sim)`` (tests) runs in its own thread once production has started.
    """
    from cellctl.cell.build import CellOptions, build_cell
    from sim_backends.plant.items import BOX_COUNT, box_centre_mm

    if options.items < 1:
        raise ConfigError(f"--items must be at least 1, got {options.items}")
    if not (math.isfinite(options.speed) and options.speed > 0):
        raise ConfigError(f"--speed must be a positive number, got {options.speed}")
    folder = Path(options.out) if options.out else Path(tempfile.mkdtemp(prefix="cellctl-sim-run-"))
    folder.mkdir(parents=True, exist_ok=True)
    config_path = run_config(options, folder)
    config = load_cell_config(config_path)
    lux = float((config.sim or {}).get("lighting", {}).get("lux", 700.0))
    report = RunReport(speed=options.speed, lux=lux, ledger=str(folder / "ledger.sqlite3"))
    timeout_s = options.timeout_s or (120.0 + options.items * 90.0 / min(options.speed, 4.0))
    started_real = time.monotonic()
    sim = SimProcess(config_path, options.speed, folder / "sim-serve.log", options.serve_timeout_s)
    controller = feeder = helper = None
    try:
        controller = build_cell(config, CellOptions(
            ledger_path=config.resolve(config.cycle.ledger), urls=sim.urls, plant_speed=options.speed,
            seed=options.seed, speed_fraction=options.speed_fraction))
        if controller.mode != "cell":
            controller.close()
            raise ConfigError(f"{options.config}: `sim run` needs the whole cell (servo link and cameras)")
        controller.start()
        t0 = sim.truth()["plant_time_s"]
        feeder = Feeder(sim, options, lambda: controller.ledger.items()).start()
        controller.start_production()
        if during is not None:
            helper = threading.Thread(target=during, args=(controller, sim), name="cellctl-sim-run-during", daemon=True)
            helper.start()
        deadline = time.monotonic() + timeout_s
        finals = ("placed", "rejected", "needs_attention")
        reported = -1
        settled_since = None
        while True:
            records = controller.ledger.items()
            done = sum(1 for r in records if r.state.value in finals)
            if progress is not None and done != reported:
                progress(done, options.items, controller.machine.state.title)
                reported = done
            if done >= options.items:
                truth = sim.truth()
                busy = [i for i in truth["items"] if i["state"] in ("on_belt", "held")]
                if not busy:
                    break
                settled_since = settled_since or time.monotonic()
                if time.monotonic() - settled_since > 60.0 / min(options.speed, 4.0):
                    break  # an item stays on the belt: reported as such
            if controller.machine.state.title == "Aborted" and helper is None:
                report.error = f"machine aborted: {controller.worker.last_error if controller.worker else ''}"
                break
            if time.monotonic() > deadline:
                report.error = f"run timed out after {timeout_s:.0f} s with {done} of {options.items} items through"
                break
            time.sleep(0.25)
        if helper is not None:
            helper.join(60.0)
        truth = sim.truth()
        report.plant_time_s = truth["plant_time_s"] - t0
        report.real_time_s = time.monotonic() - started_real
        if feeder.error and not report.error:
            report.error = feeder.error
        feeder.stop()
        feeder_done = feeder
        feeder = None
        controller.stop_cycle()  # the last item's cycle ends (its times are kept)
        centres = [box_centre_mm(i) for i in range(BOX_COUNT)]
        boxes = {b.name: plant_box_index(b, centres) for b in config.cycle.boxes}
        report.items = _item_reports(controller, feeder_done, truth, boxes, options)
        report.extra_ledger_records = max(0, len(controller.ledger.items()) - len(feeder_done.fed))
        (folder / "report.json").write_text(json.dumps(
            {"summary": report.summary(), "items": [i.__dict__ for i in report.items]}, indent=1))
    finally:
        if feeder is not None:
            feeder.stop()
        if controller is not None:
            controller.close()
        sim.close()
    return report


def _item_reports(controller, feeder: Feeder, truth: dict[str, Any], boxes: dict[str, int | None],
                  options: RunOptions) -> list[ItemReport]:
    records = controller.ledger.items()
    plant = {i["id"]: i for i in truth["items"]}
    truth_geometry = TruthGeometry(controller.config, options.seed)
    cycle = controller.cycle
    speed = options.speed
    out = []
    for index, fed in enumerate(feeder.fed):
        number = index + 1
        record = records[index] if index < len(records) else None
        item = plant.get(fed["id"], {})
        expected = "reject" if number in options.wrong_items else "box"
        ledger_box = record.box if record is not None and record.state is ItemState.PLACED else None
        plant_state = item.get("state", "missing")
        placed = (expected == "box" and ledger_box is not None and plant_state == "in_box"
                  and boxes.get(ledger_box) == item.get("box"))
        pick = cycle.picks.get(record.item_id) if record is not None else None
        grab = item.get("grab")
        error_mm = error_deg = None
        truth_world = None
        if grab is not None and record is not None and record.model_path and item.get("model_view"):
            # Σ_M at the grab: the surface point the model photo shows at origin_px,
            # carried with the item from its photo pose (sim_backends.scene.truth).
            mx, my, mheading = truth_geometry.model_origin_at_grab(record.model_path, fed["cloth"], item)
            cx, cy, _ = grab["pads_centre_mm"]
            truth_world = [round(mx, 2), round(my, 2), round(wrap_deg(mheading), 2)]
            error_mm = math.hypot(cx - mx, cy - my)
            # The hand's x axis (pads 1→2 point along −x_H) against Σ_M's x axis.
            # Modulo a half turn: the pad square and the drop are the same turned by 180°
            # (cellctl.cell.vision.half_turn).
            error_deg = wrap_half(grab["pads_heading_deg"] - PAD_HEADING_AT_ZERO_DEG - mheading)
        times = cycle.item_times.get(record.item_id, {}) if record is not None else {}
        arrived, finished = (iso_s(record.arrived_at), iso_s(record.finished_at)) if record is not None else (None, None)
        recognitions = len(controller.ledger.recognitions(record.item_id)) if record is not None else 0
        out.append(ItemReport(
            number=number, plant_id=fed["id"], cloth=fed["cloth"], ledger_id=record.item_id if record else None,
            expected=expected, ledger_state=record.state.value if record else None, ledger_box=ledger_box,
            reject_reason=record.reject_reason if record else None, plant_state=plant_state, plant_box=item.get("box"),
            placed_in_own_box=placed,
            recognized_world=[round(pick.x_mm, 2), round(pick.y_mm, 2), round(wrap_deg(pick.yaw_deg), 2)] if pick else None,
            truth_world=truth_world,
            pick_error_mm=round(error_mm, 2) if error_mm is not None else None,
            pick_theta_error_deg=round(error_deg, 2) if error_deg is not None else None,
            cycle_time_plant_s=round((finished - arrived) * speed, 2) if arrived and finished else None,
            overhead_s=round(times["overhead"], 3) if "overhead" in times else None,
            recognition_s=round(times.get("vision", 0.0), 3) if times else None,
            planning_s=round(times.get("planning", 0.0), 3) if times else None,
            recognitions=recognitions,
        ))
    return out
