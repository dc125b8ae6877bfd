"""A controlled stop with no box for the item in the pads, in the simulated cell (real
protocols): the arm puts the item back on the belt where it picked it, the cell reaches
Stopped with the pads free, and the next Start picks it again into its own box."""

from __future__ import annotations

from pathlib import Path

import pytest

from cellctl.errors import SupervisorError
from sim_backends.run import RunOptions, run_simulation
from tests.cellctl.daemon.conftest import wait_for

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.timeout(400)


class StopWithNoBox:
    """The cell's box assignment, but the first place finds no box and a Stop comes with it."""

    def __init__(self, boxes, machine) -> None:
        self.boxes, self.machine = boxes, machine
        self.check_free = boxes.check_free  # the check before the pick still passes
        self.refused: list[str] = []

    def __call__(self, item_id: str) -> str:
        if not self.refused:
            self.refused.append(item_id)
            self.machine.command("stop", source="test", reason="the operator's stop while the arm carries an item")
            raise SupervisorError(f"no free box left for item {item_id} (the test took them)")
        return self.boxes(item_id)


def test_a_stop_with_no_box_puts_the_item_back_and_the_next_start_places_it(tmp_path):
    seen: dict = {}

    def stop_at_the_place(controller, sim):
        try:
            cycle = controller.cycle
            cycle.box_for = StopWithNoBox(cycle.box_for, controller.machine)
            wait_for(lambda: controller.machine.state.title == "Stopped", 240, "Stopped after the put-back", poll_s=0.05)
            record = controller.ledger.items()[-1]
            seen["record"] = record
            seen["steps"] = [(s.step, s.outcome) for s in controller.ledger.steps(record.item_id)]
            seen["plant"] = next(i for i in sim.truth()["items"] if i["state"] != "removed_by_operator")
            seen["vacuum"] = controller.devices.io.read_inputs().vacuum
            seen["pick"] = cycle.picks.get(record.item_id)
            controller.start_production(timeout_s=60)
        except BaseException as err:  # reported by the test thread
            seen["error"] = err

    options = RunOptions(config=REPO / "config" / "cell.sim.yaml", items=1, seed=3, speed=2.0, out=tmp_path)
    report = run_simulation(options, during=stop_at_the_place)
    assert "error" not in seen, seen.get("error")
    record, plant = seen["record"], seen["plant"]
    assert record.state.value == "at_pick" and record.current_step is None, record
    assert ("put_back", "ok") in seen["steps"] and ("place", "ok") not in seen["steps"], seen["steps"]
    # On the belt, where the pads picked it (the plant's truth), the pads free.
    assert plant["state"] == "on_belt", plant
    pick = seen["pick"]
    assert abs(plant["x_mm"] - pick.x_mm) < 15.0 and abs(plant["y_mm"] - pick.y_mm) < 15.0, (plant, pick)
    assert not any(seen["vacuum"])
    # Reset and Start: recognised again, picked, into its own box.
    item = report.items[0]
    assert item.placed_in_own_box, (item, report.error)
