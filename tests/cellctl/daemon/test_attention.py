"""The operator's attention list (cellctl.daemon.attention.findings_for) and
the service pieces around the whole cell: the supervisor loop's watchdog gate
on the cell's threads, and a safe state that keeps a held item held."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from cellctl.cell.devices import CellDevices
from cellctl.daemon.attention import MAX_ITEMS_LISTED, findings_for
from cellctl.daemon.notify import Heartbeat
from cellctl.daemon.service import SupervisorLoop

HEALTHY = {"estop_healthy": True, "door_closed": True, "air_pressure_ok": True, "vacuum": [False] * 4}


def _inputs(**changes):
    return {**HEALTHY, **changes}


def test_a_healthy_running_cell_needs_nothing():
    assert findings_for(state="Execute", inputs=HEALTHY) == []


@pytest.mark.parametrize("inputs, state, what, do", [
    (_inputs(door_closed=False), "Aborted", "door is open", "reset button"),
    (_inputs(air_pressure_ok=False), "Suspended", "air pressure is low", "resumes by itself"),
    (_inputs(vacuum=[True, True, False, False]), "Stopped", "pad(s) 1, 2 hold something", "cellctl resolve"),
])
def test_each_input_fault_says_what_and_what_to_do(inputs, state, what, do):
    findings = findings_for(state=state, inputs=inputs)
    assert any(what in f["what"] and do in f["do"] for f in findings), findings


def test_low_pressure_with_the_compressor_off_is_expected():
    assert findings_for(state="Stopped", inputs=_inputs(air_pressure_ok=False), compressor_on=False) == []


def test_a_cycle_failure_names_the_error_and_the_restart():
    findings = findings_for(state="Aborted", stop_reason="joint move stopped", stop_source="cycle", inputs=HEALTHY,
                            cycle_error="joint S1 faulted: following error too large")
    assert findings[0]["what"].startswith("The pick cycle failed") and "following error" in findings[0]["what"]
    assert "cellctl clear" in findings[0]["do"]


def test_a_safety_abort_after_the_chain_closed_asks_for_the_reset_button():
    findings = findings_for(state="Aborted", stop_reason="E-stop chain open", stop_source="interlock", inputs=HEALTHY)
    assert len(findings) == 1 and "reset button" in findings[0]["do"]


def test_drive_faults_and_items_are_listed_with_where_to_look():
    flagged = [{"item_id": f"item-{n}", "attention": {"step": "place", "reason": "place failed: timeout"}}
               for n in range(MAX_ITEMS_LISTED + 2)]
    findings = findings_for(state="Aborted", inputs=HEALTHY, drive_faults={"E1": "0x8611 following error too large"},
                            flagged_items=flagged)
    assert any("Drive E1" in f["what"] and "cellctl reset" in f["do"] for f in findings)
    items = [f for f in findings if f["what"].startswith("Item ")]
    assert len(items) == MAX_ITEMS_LISTED and "box" in items[0]["do"] and "cellctl resolve item-0" in items[0]["do"]
    assert findings[-1]["what"] == "2 more items need attention."


def test_a_held_item_of_the_ledger_is_carried_on_or_looked_for():
    held = findings_for(state="Stopped", inputs=_inputs(vacuum=[True] * 4), held_item="item-7")
    assert held == [{"what": "Item item-7 is held by the suction pads.",
                     "do": "`cellctl reset` and `cellctl start` carry it on into its box."}]
    gone = findings_for(state="Stopped", inputs=HEALTHY, held_item="item-7")
    assert "no vacuum switch reports it" in gone[0]["what"]


def test_an_unanswering_coupler_is_a_finding():
    findings = findings_for(state="Aborted", io_error="io[tcp://10.0.0.2:502]: no reply within 0.3 s")
    assert "does not answer" in findings[0]["what"] and "cable" in findings[0]["do"]


def test_the_loop_stops_beating_when_a_thread_of_the_cell_dies():
    from cellctl.errors import SupervisorError

    dead = {"thread": ""}
    heartbeat = Heartbeat()

    def tick():  # as CellController.supervise: a dead thread fails the tick
        if dead["thread"]:
            raise SupervisorError(f"the {dead['thread']} thread of the cell died")

    controller = SimpleNamespace(tick=tick)
    loop = SupervisorLoop(controller, heartbeat, 0.01)
    loop.start()
    try:
        time.sleep(0.1)
        assert heartbeat.age_s() < 0.1
        dead["thread"] = "cycle"
        time.sleep(0.3)
        assert heartbeat.age_s() >= 0.25
    finally:
        loop.stop()


class _Coupler:
    """The two calls of DigitalIO that the safe state uses (a unit test of the rule)."""

    def __init__(self, vacuum):
        self.vacuum = vacuum
        self.kept = None

    def read_inputs(self):
        return SimpleNamespace(vacuum=self.vacuum)

    def safe_state(self, *, keep=()):
        self.kept = list(keep)


def test_the_safe_state_keeps_a_held_item_held():
    coupler = _Coupler((True, True, False, True))
    CellDevices(None, coupler).outputs_safe()
    assert coupler.kept == ["valve_1", "valve_2", "valve_4", "compressor"]
    empty = _Coupler((False,) * 4)
    CellDevices(None, empty).outputs_safe()
    assert empty.kept == []


class _BusyMotion:
    """A ManualMotion that is homing (the refusal rule; the motion itself is tested in test_motion)."""

    def __init__(self):
        self.aborted = 0

    def status(self):
        return {"motion": "homing"}

    def abort(self):
        self.aborted += 1

    def close(self):
        pass


def test_commands_and_mode_changes_wait_for_manual_motion_but_stop_and_abort_do_not():
    from cellctl.cell.controller import CellController
    from cellctl.daemon.controller import ApiController
    from cellctl.errors import SupervisorError
    from cellctl.supervisor.packml import PackMLMachine, State, UnitMode

    machine = PackMLMachine(initial=State.STOPPED, mode=UnitMode.MAINTENANCE)
    motion = _BusyMotion()
    cell = CellController(None, None, cycle=False, machine=machine)
    cell.motion = motion
    controller = ApiController(cell)
    try:
        with pytest.raises(SupervisorError, match="refused while manual motion runs \\(homing\\)"):
            controller.command("reset")
        with pytest.raises(SupervisorError, match="mode production refused while manual motion runs"):
            controller.command("mode", mode="production")
        assert machine.state is State.STOPPED and machine.mode is UnitMode.MAINTENANCE
        controller.command("abort")
        assert motion.aborted == 1  # Aborting cancels the manual motion
    finally:
        controller.close()
        cell.close()


@pytest.mark.parametrize("state, first_words", [("Aborted", "Ship the full boxes"), ("Execute", "`cellctl stop`")])
def test_a_rack_with_every_box_given_out_asks_for_a_box_exchange(state, first_words):
    boxes = {"box_set": 3, "total": 12, "in_use": 12, "free": []}
    findings = findings_for(state=state, inputs=HEALTHY, boxes=boxes,
                            cycle_error="no free box left for item item-9 (12 boxes, all assigned)")
    assert findings[0]["what"] == "Every box of box set 3 is given out (12 of 12)."
    assert findings[0]["do"].startswith(first_words) and "cellctl boxes exchange --note TEXT" in findings[0]["do"]
    assert ("`cellctl clear`, `cellctl reset`" in findings[0]["do"]) == (state == "Aborted")
    assert len(findings) == 1  # not also the generic "the pick cycle failed"
    assert findings_for(state=state, inputs=HEALTHY, boxes={**boxes, "free": ["box-12"], "in_use": 11}) == (
        [] if state == "Execute" else findings_for(state=state, inputs=HEALTHY))


def test_pads_holding_an_item_flagged_at_the_place_name_that_item():
    # The soak's following errors mid-carry: the ledger flags the item at the place, the cups still hold it.
    flagged = [{"item_id": "item-9", "attention": {"step": "place", "reason": "place failed: 0x8611"}},
               {"item_id": "item-3", "attention": {"step": "index", "reason": "index failed"}}]
    findings = findings_for(state="Aborted", inputs=_inputs(vacuum=[True] * 4), flagged_items=flagged)
    pads = findings[0]
    assert "most likely item item-9" in pads["what"] and "does not expect" not in pads["what"]
    assert "cellctl resolve item-9 --outcome placed|rejected" in pads["do"] and "valve_N=0" in pads["do"]
    assert sum(f["what"].startswith("Item ") for f in findings) == 2  # both still listed

    two = flagged + [{"item_id": "item-4", "attention": {"step": "pick", "reason": "pick failed"}}]
    unknown = findings_for(state="Aborted", inputs=_inputs(vacuum=[True] * 4), flagged_items=two)[0]
    assert "does not expect" in unknown["what"] and "cellctl resolve ITEM" in unknown["do"]


def test_a_stop_that_is_not_confirmed_comes_first_and_names_the_drives():
    unconfirmed = {"drives": "StopNotConfirmedError: servo: stop not confirmed on S2, E1 within 0.25 s",
                   "abort": "quick stop not confirmed: servo: stop not confirmed on S2, E1 within 0.25 s"}
    findings = findings_for(state="Aborting", inputs=_inputs(estop_healthy=False), unconfirmed_stops=unconfirmed)
    assert findings[0]["what"].startswith("Safe stop not confirmed (abort)")
    assert "stop not confirmed on S2, E1" in findings[1]["what"] and "Keep out of the cell" in findings[1]["do"]
    assert "STO request" in findings[1]["do"]
    assert any("E-stop chain is open" in f["what"] for f in findings[2:])
