"""E-stop in the middle of a belt index and of a pick, in the simulated cell: the drives see it at
once (STO), the controller aborts, the ledger stays consistent, and a reset
(chain closed, reset button) brings the cell back to finish the run."""

from __future__ import annotations

import contextlib

import time
from pathlib import Path

import pytest

from cellctl.errors import SupervisorError
from cellctl.ledger import Ledger
from sim_backends.run import RunOptions, run_simulation

REPO = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.timeout(400)


def wait_for(predicate, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.002)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


@pytest.mark.parametrize("step", ["model", "index", "recognize", "pick", "place"])
def test_estop_during_a_step_then_reset(tmp_path, step):
    seen: dict = {}

    def estop_during_pick(controller, sim):
        try:
            wait_for(lambda: any(r.current_step == step for r in controller.ledger.items()), 120, f"step {step}")
            servo = controller.devices.servo
            t0 = time.monotonic()
            sim.post("/safety", {"estop_healthy": False})
            wait_for(lambda: all(s.sto_active for s in servo.states().values()), 5, "STO on every drive")
            seen["sto_s"] = time.monotonic() - t0
            wait_for(lambda: controller.machine.state.title == "Aborted", 10, "Aborted")
            seen["aborted_s"] = time.monotonic() - t0
            seen["motion_while_open"] = sim.truth()["motion_while_estop_open"]
            # The cycle thread may still be inside the interrupted device call
            # when the machine reaches Aborted; it closes the step when that
            # call fails, so wait (bounded) for the ledger to settle.
            with contextlib.suppress(AssertionError):
                wait_for(lambda: all(r.current_step is None for r in controller.ledger.items()), 5, "steps closed")
            seen["states_after"] = {r.item_id: (r.state.value, r.current_step) for r in controller.ledger.items()}
            sim.post("/safety", {"estop_healthy": True})
            time.sleep(0.3)
            sim.post("/safety", {"reset_button": True})
            time.sleep(0.3)
            sim.post("/safety", {"reset_button": False})
            for _ in range(3):
                try:
                    controller.start_production(timeout_s=3)
                    break
                except SupervisorError as err:
                    seen.setdefault("start_refused", "")
                    seen["start_refused"] += str(err)
                    if "still hold an item" in str(err):
                        # An item still in the pads (E-stop keeps the valves open)
                        # blocks Start until the operator releases it.
                        io = controller.devices.io
                        io.set_valves([1, 2, 3, 4], False)
                        io.set_output("blow_off", True)
                        time.sleep(0.3)
                        io.set_output("blow_off", False)
                        wait_for(lambda: not any(io.read_inputs().vacuum), 10, "the pads to let go")
                    elif "photo-eye beam" in str(err):
                        # The flagged item still lies at the model station: the
                        # operator takes it off the belt (as the attention list says).
                        for item in sim.truth()["items"]:
                            if item["state"] == "on_belt" and abs(item["y_mm"] + 900.0) < 200.0:
                                sim.delete(f"/items/{item['id']}")
                                seen["taken_off_the_belt"] = item["id"]
                    else:
                        raise
            else:
                controller.start_production(timeout_s=60)
            seen["resumed"] = controller.machine.state.title
        except BaseException as err:  # reported by the test thread
            seen["error"] = err

    options = RunOptions(config=REPO / "config" / "cell.sim.yaml", items=2, seed=2, speed=2.0, out=tmp_path)
    report = run_simulation(options, during=estop_during_pick)
    assert "error" not in seen, seen.get("error")
    # The drives' STO input is the chain itself: every drive reports it within a
    # few servo periods of TPDO latency; the controller's abort follows its 5 ms poll.
    print(f"E-stop: STO seen on every drive after {seen['sto_s'] * 1000:.0f} ms, machine Aborted after "
          f"{seen['aborted_s'] * 1000:.0f} ms (real time, K = {options.speed:g})")  # for docs/cycle.md (pytest -s)
    assert seen["sto_s"] < 0.5 and seen["aborted_s"] < 2.0, seen
    assert seen["motion_while_open"] == 0  # the plant's own count of targets moved with the chain open
    # The item caught in the step is never lost: after a step with no item in
    # the pads (model photo, recognition) the cycle resumes it into its own
    # box; after a physical step it is flagged (needs_attention, no open step).
    first = report.items[0]
    assert seen["states_after"][first.ledger_id][1] is None
    if step in ("model", "recognize"):
        assert first.placed_in_own_box, first
    else:
        assert first.ledger_state == "needs_attention", first
    if "taken_off_the_belt" in seen:  # flagged at the model station: Start named it, the operator took it away
        assert step == "index" and first.plant_state == "removed_by_operator", (seen, first)
    if step == "place":  # the item was in the pads: Start waited for the operator
        assert "still hold an item" in seen.get("start_refused", ""), seen
    assert seen["resumed"] == "Execute"
    # After the reset the cell carries on: the next item lands in its own box.
    second = report.items[1]
    assert second.placed_in_own_box, second
    with Ledger.open(tmp_path / "ledger.sqlite3", readonly=True) as ledger:
        assert ledger.integrity_check() == "ok"
        kinds = [t["to_name"] for t in ledger.transitions()]
        assert "Aborted" in kinds and kinds[-1] in ("Execute", "Stopped", "Stopping")
