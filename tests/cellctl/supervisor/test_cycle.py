"""The pick cycle against a small in-memory cell.

The fake devices read the ledger through a second, read-only connection at
the moment they are told to move: that is how the tests see that each
record is committed BEFORE the physical step.
"""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import pytest

from cellctl.errors import DeviceFaultError, DriverTimeoutError, SafetyRangeError, SupervisorError
from cellctl.ledger import ItemState, Ledger
from cellctl.ledger.database import LedgerError
from cellctl.supervisor.cycle import (
    CycleSettings,
    CycleInterrupted,
    CycleWorker,
    ModelFiles,
    PickCycle,
    Pose,
)
from cellctl.supervisor.packml import PackMLMachine, State

I = ItemState
FAR = Pose(6.0, -4.0, 690.0, 5.0, 0.80, True, 35.0)
NEAR = Pose(0.5, 0.3, 684.0, 0.2, 0.93, True, 30.0)
ABSENT = Pose(80.0, 40.0, 600.0, 90.0, 0.05, False, 33.0)


class FakeCell:
    """Belt, IO, cameras, vision and arm of a cell, in memory."""

    def __init__(self, ledger_path: Path, folder: Path, *, poses, vacuum=(True,), arrivals=1,
                 lift_keeps=True, release_ok=True, unreachable=False, fault_in=None, refuse_boxes=()) -> None:
        self.reader = Ledger.open(ledger_path, readonly=True)
        self.folder = folder
        self.poses = list(poses)
        self.vacuum = list(vacuum)
        self.arrivals = arrivals
        self.lift_keeps = lift_keeps
        self.release_ok = release_ok
        self.unreachable = unreachable
        self.fault_in = fault_in
        self.refuse_boxes = set(refuse_boxes)
        self.boxes_reached: list[str] = []
        self.held = False
        self.calls: list[tuple[str, str | None, str | None]] = []
        self.on_call = None

    def close(self):
        self.reader.close()

    def _seen(self, name: str) -> None:
        items = self.reader.items()
        item = items[-1] if items else None
        self.calls.append((name, item.state.value if item else None, item.current_step if item else None))
        if self.fault_in == name:
            raise DeviceFaultError("drive S2 following error", device="servo")
        if self.on_call:
            self.on_call(name)

    def names(self) -> list[str]:
        return [c[0] for c in self.calls]

    def seen(self, name: str) -> tuple[str | None, str | None]:
        return next((state, step) for n, state, step in self.calls if n == name)

    # belt
    def wait_photo_eye(self, name, edge="rising", timeout_s=10.0):
        if self.arrivals <= 0:
            time.sleep(min(timeout_s, 0.02))
            raise DriverTimeoutError(f"no {edge} edge of photo-eye {name!r}", device="conveyor")
        self.arrivals -= 1
        self._seen("arrival")

    def index(self, distance_mm, speed_mm_s, timeout_s):
        self._seen("index")
        self.indexed_mm = distance_mm
        return distance_mm - 0.4

    # io
    def set_valves(self, pads, on):
        self._seen("valves_on" if on else "valves_off")
        if not on:
            self.held = False

    def set_output(self, name, on):
        self._seen(f"{name}_{'on' if on else 'off'}")

    def wait_vacuum(self, pads, timeout_s, *, present=True):
        if present:
            ok = self.vacuum.pop(0) if self.vacuum else True
            if not ok:
                raise DriverTimeoutError("vacuum on pad(s) 1, 2, 3, 4 not seen within 1 s", device="io")
            self.held = True
            return None
        if not self.release_ok:
            raise DriverTimeoutError("vacuum released on pad(s) 1, 2, 3, 4 not seen within 1 s", device="io")

    def read_inputs(self):
        return SimpleNamespace(vacuum=(self.held,) * 4)

    # cameras
    def grab(self, timeout_s=None):
        self._seen("model_photo")
        return "model photo"

    def grab_pair(self, timeout_s=None):
        self._seen("stereo")
        return "left", "right"

    # vision
    def build_model(self, item_id, photo):
        photo_path = self.folder / f"{item_id}.png"
        model_path = self.folder / f"{item_id}.npz"
        photo_path.write_bytes(f"photo of {item_id}".encode())
        model_path.write_bytes(f"model of {item_id}".encode())
        return ModelFiles(photo_path, model_path)

    def recognize(self, item_id, left, right):
        return self.poses.pop(0)

    # arm
    def move_to_observation(self):
        self._seen("observe")

    def move_over(self, pose):
        self._seen("move_over")

    def check_pick(self, pose):
        self._seen("check_pick")
        if self.unreachable:
            raise SafetyRangeError("refused: wrist at (700.0, 0.0, -118.0) mm leaves the safe volume")

    def approach_and_descend(self, pose):
        self._seen("descend")

    def lift(self):
        self._seen("lift")
        if not self.lift_keeps:
            self.held = False

    def move_to_box(self, box):
        self._seen("to_box")
        if box in self.refuse_boxes:
            raise SafetyRangeError(f"refused: above box {box} at [-40.0, 900.0, 300.0] mm is out of reach")
        self.boxes_reached.append(box)


@pytest.fixture
def setup(tmp_path):
    made = []

    def make(*, settings=None, box_for=None, **cell_args):
        folder = tmp_path / f"cell-{len(made)}"
        folder.mkdir()
        ledger = Ledger.open(folder / "ledger.sqlite3")
        machine = PackMLMachine(initial=State.EXECUTE)
        cell = FakeCell(folder / "ledger.sqlite3", folder, **cell_args)
        config = CycleSettings(arrival_timeout_s=0.05, blow_off_s=0.001, **(settings or {}))
        cycle = PickCycle(ledger=ledger, machine=machine, belt=cell, io=cell, model_camera=cell, stereo=cell,
                          vision=cell, arm=cell, config=config, **({"box_for": box_for} if box_for else {}))
        made.append((ledger, cell))
        return cycle, cell

    yield make
    for ledger, cell in made:
        cell.close()
        ledger.close()


def run_one(cycle: PickCycle) -> str:
    item = cycle.wait_arrival("shirt-1")
    return cycle.run_item(item.item_id).state


def test_a_good_item_is_placed_and_every_step_was_committed_first(setup):
    cycle, cell = setup(poses=[FAR, NEAR])
    assert run_one(cycle) is I.PLACED
    assert cell.names() == ["arrival", "model_photo", "index", "observe", "stereo", "move_over", "stereo",
                            "check_pick", "descend", "valves_on", "lift", "to_box", "valves_off",
                            "blow_off_on", "blow_off_off", "observe"]
    # What the ledger file said when the device was told to move:
    assert cell.seen("model_photo") == ("arrived", "model")
    assert cell.seen("index") == ("modelled", "index")
    assert cell.seen("stereo") == ("at_pick", "recognize")
    assert cell.seen("descend") == ("picking", "pick")
    assert cell.seen("to_box") == ("placing", "place")
    record = cycle.ledger.item("shirt-1")
    assert record.box == "box-shirt-1" and record.pose.x_mm == NEAR.x_mm
    assert len(cycle.ledger.recognitions("shirt-1")) == 2
    assert record.model_sha256 and record.photo_path.endswith("shirt-1.png")


def test_not_found_is_rejected_without_touching_it(setup):
    cycle, cell = setup(poses=[ABSENT])
    assert run_one(cycle) is I.REJECTED
    assert "descend" not in cell.names() and "valves_on" not in cell.names()
    assert cycle.ledger.item("shirt-1").reject_reason == "item not found at the pick station"


def test_no_convergence_is_rejected(setup):
    cycle, cell = setup(poses=[FAR] * 4)
    assert run_one(cycle) is I.REJECTED
    assert cell.names().count("move_over") == 3 and cell.names().count("stereo") == 4


def test_unreachable_pick_is_rejected_before_any_motion(setup):
    cycle, cell = setup(poses=[NEAR], unreachable=True)
    assert run_one(cycle) is I.REJECTED
    assert "descend" not in cell.names()
    assert "safe range" in cycle.ledger.item("shirt-1").reject_reason


def test_no_vacuum_retries_then_places(setup):
    cycle, cell = setup(poses=[NEAR, NEAR], vacuum=[False, True])
    assert run_one(cycle) is I.PLACED
    picks = [s for s in cycle.ledger.steps("shirt-1") if s.step == "pick"]
    assert [(s.attempt, s.outcome) for s in picks] == [(1, "failed"), (2, "ok")]
    assert "vacuum not confirmed" in picks[0].detail
    first_off = cell.names().index("valves_off")
    assert cell.names()[first_off + 1] == "lift"  # valves closed before lifting away


def test_no_vacuum_twice_is_rejected(setup):
    cycle, cell = setup(poses=[NEAR, NEAR], vacuum=[False, False])
    assert run_one(cycle) is I.REJECTED
    assert "after 2 attempts" in cycle.ledger.item("shirt-1").reject_reason


def test_vacuum_lost_in_the_lift_is_a_failed_pick(setup):
    cycle, cell = setup(poses=[NEAR, NEAR], lift_keeps=False)
    assert run_one(cycle) is I.REJECTED
    picks = [s for s in cycle.ledger.steps("shirt-1") if s.step == "pick"]
    assert all("vacuum lost during the lift" in s.detail for s in picks)


def test_release_not_confirmed_needs_attention(setup):
    cycle, cell = setup(poses=[NEAR], release_ok=False)
    assert run_one(cycle) is I.NEEDS_ATTENTION
    record = cycle.ledger.item("shirt-1")
    assert record.attention_step == "place" and "box-shirt-1" in record.attention_check


def test_a_device_fault_in_a_step_flags_the_item_and_raises(setup):
    cycle, cell = setup(poses=[NEAR], fault_in="descend")
    with pytest.raises(DeviceFaultError, match="following error"):
        run_one(cycle)
    record = cycle.ledger.item("shirt-1")
    assert record.state is I.NEEDS_ATTENTION and record.attention_step == "pick"
    assert "servo: drive S2 following error" in record.attention_reason


def test_a_hold_stops_at_a_safe_point_and_the_item_resumes(setup):
    cycle, cell = setup(poses=[FAR, NEAR, NEAR])

    def hold_once(name):
        if name == "stereo" and cycle.machine.state is State.EXECUTE and cell.names().count("stereo") == 1:
            cycle.machine.command("hold")

    cell.on_call = hold_once
    with pytest.raises(CycleInterrupted, match="cycle paused before recognize: machine in Holding"):
        run_one(cycle)
    record = cycle.ledger.item("shirt-1")
    assert record.state is I.AT_PICK and record.current_step is None
    assert [r.item_id for r in cycle.resumable()] == ["shirt-1"]
    cycle.machine.state_complete(State.HOLDING)
    cycle.machine.command("unhold")
    cycle.machine.state_complete(State.UNHOLDING)
    assert cycle.run_item("shirt-1").state is I.PLACED
    assert "move_over" not in cell.names()  # the second recognition was already close enough


def test_not_in_execute_nothing_moves(setup):
    cycle, cell = setup(poses=[NEAR])
    cycle.machine.command("stop")
    with pytest.raises(CycleInterrupted, match="before arrival: machine in Stopping"):
        cycle.wait_arrival()
    assert cell.calls == []


def test_the_worker_thread_runs_items_and_aborts_on_a_fault(setup):
    cycle, cell = setup(poses=[NEAR, NEAR], arrivals=2)
    with CycleWorker(cycle, poll_s=0.01) as worker:
        deadline = time.monotonic() + 10
        while worker.items_done < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert cycle.machine.state is State.EXECUTE  # an empty belt is not a fault
    assert [r.state for r in cycle.ledger.items()] == [I.PLACED, I.PLACED]
    cycle2, cell2 = setup(poses=[NEAR], arrivals=1, fault_in="to_box")
    with CycleWorker(cycle2, poll_s=0.01) as worker:
        cycle2.machine.wait_for([State.ABORTING], timeout_s=10)
    assert "following error" in worker.last_error
    assert cycle2.ledger.items()[-1].attention_step == "place"


def test_an_item_already_in_the_arrival_beam_is_recorded_without_an_edge(setup):
    cycle, cell = setup(poses=[NEAR], arrivals=0)
    cell.photo_eyes = lambda: {"model_station": True}  # its edge came while nobody watched
    record = cycle.wait_arrival("shirt-9")
    assert record is not None and record.item_id == "shirt-9" and record.state is I.ARRIVED
    assert "arrival" not in cell.names()  # no belt run for it


def test_a_flagged_item_in_the_arrival_beam_stops_the_cycle_with_its_name(setup):
    cycle, cell = setup(poses=[NEAR])
    cycle.ledger.add_item("shirt-1")
    cycle.ledger.recover()  # a restart: the item at the model station is flagged
    cell.photo_eyes = lambda: {"model_station": True}
    with pytest.raises(SupervisorError, match="item shirt-1 \\(needs attention\\) lies in the model_station"):
        cycle.wait_arrival()
    assert [r.item_id for r in cycle.ledger.items()] == ["shirt-1"]  # not recorded twice
    assert cycle.item_in_arrival_beam() == "shirt-1"


def test_a_resumed_held_item_no_longer_in_the_pads_is_flagged_not_placed(setup):
    cycle, cell = setup(poses=[NEAR])
    item = cycle.wait_arrival("shirt-1")
    cell.on_call = lambda name: cycle.machine.command("hold") if name == "lift" else None
    with pytest.raises(CycleInterrupted):
        cycle.run_item(item.item_id)
    assert cycle.ledger.item("shirt-1").state is I.HELD
    cycle.machine.state_complete(State.HOLDING)
    cell.held = False  # the item fell off / was taken away while the cell was held
    cycle.machine.command("unhold")
    cycle.machine.state_complete(State.UNHOLDING)
    record = cycle.run_item("shirt-1")
    assert record.state is I.NEEDS_ATTENTION and record.attention_step == "place"
    assert "to_box" not in cell.names()


def test_an_item_that_fell_during_the_transfer_is_flagged_not_placed(setup):
    cycle, cell = setup(poses=[NEAR])
    item = cycle.wait_arrival("shirt-1")
    cell.on_call = lambda name: setattr(cell, "held", False) if name == "to_box" else None  # a leak on the way
    record = cycle.run_item(item.item_id)
    assert record.state is I.NEEDS_ATTENTION and record.attention_step == "place"
    assert "fell during the transfer" in record.attention_reason


@pytest.mark.parametrize("offset_mm, centre, expected_mm", [
    (-130.0, True, 1330.0),   # a long item's centre 130 mm short of the station: index 130 mm further
    (25.0, True, 1175.0),
    (-130.0, False, 1200.0),  # centring off: the nominal distance
    (-450.0, True, 1200.0),   # a photo that cannot be trusted (beyond max_centre_offset_mm): nominal
])
def test_the_index_brings_the_item_centre_to_the_pick_station(tmp_path, offset_mm, centre, expected_mm):
    ledger = Ledger.open(tmp_path / "ledger.sqlite3")
    cell = FakeCell(tmp_path / "ledger.sqlite3", tmp_path, poses=[NEAR])
    cell.belt_offset_mm = lambda item_id: offset_mm
    cycle = PickCycle(ledger=ledger, machine=PackMLMachine(initial=State.EXECUTE), belt=cell, io=cell,
                      model_camera=cell, stereo=cell, vision=cell, arm=cell,
                      config=CycleSettings(arrival_timeout_s=0.05, blow_off_s=0.001, centre_items=centre))
    try:
        assert run_one(cycle) is ItemState.PLACED
        assert cell.indexed_mm == expected_mm
        index_step = next(s for s in ledger.steps("shirt-1") if s.step == "index")
        assert (f"centre {offset_mm:+.1f} mm" in index_step.detail) == (expected_mm != 1200.0)
    finally:
        cell.close()
        ledger.close()


def test_not_found_after_a_failed_pick_needs_attention_not_the_reject_bin(setup):
    # The pads lifted it and lost it: it is not on the belt riding into the bin (a soak found
    # it still hanging in the pads), so the operator is sent to look, at step pick.
    cycle, cell = setup(poses=[NEAR, ABSENT], lift_keeps=False)
    record = cycle.run_item(cycle.wait_arrival("shirt-1").item_id)
    assert record.state is I.NEEDS_ATTENTION and record.attention_step == "pick"
    assert "not found at the pick station after a failed pick (vacuum lost during the lift" in record.attention_reason


def test_a_stop_while_the_item_is_in_the_pads_places_it_then_the_worker_rests(setup):
    cycle, cell = setup(poses=[NEAR])
    item = cycle.wait_arrival("shirt-1")
    cell.on_call = lambda name: cycle.machine.command("stop") if name == "lift" else None
    record = cycle.run_item(item.item_id)  # no CycleInterrupted: Stopping finishes the place
    assert cycle.machine.state is State.STOPPING
    assert record.state is I.PLACED and not cell.held
    names = cell.names()
    assert names.index("lift") < names.index("to_box") < len(names) - 1 - names[::-1].index("observe")


def test_a_stop_before_the_pick_leaves_the_item_on_the_belt_and_parks_the_arm(setup):
    cycle, cell = setup(poses=[NEAR], arrivals=1)
    stopped = []

    def stop_at_stereo(name):
        if name == "stereo" and not stopped:
            stopped.append(cycle.machine.command("stop"))

    cell.on_call = stop_at_stereo
    worker = CycleWorker(cycle, poll_s=0.01).start()
    try:
        deadline = time.monotonic() + 10
        while not stopped and time.monotonic() < deadline:
            time.sleep(0.01)
        assert worker.wait_at_rest(10.0)
    finally:
        worker.stop()
    record = cycle.ledger.items()[-1]
    assert record.state in (I.AT_PICK, I.RECOGNIZED) and record.current_step is None  # resumable, not picked
    assert "descend" not in cell.names()
    assert cell.names()[-1] == "observe"  # parked at the controlled stop
    assert cycle.machine.state is State.STOPPING and worker.last_error == ""


def test_a_hold_with_the_item_in_the_pads_still_stops_before_the_place(setup):
    cycle, cell = setup(poses=[NEAR])
    item = cycle.wait_arrival("shirt-1")
    cell.on_call = lambda name: cycle.machine.command("hold") if name == "lift" else None
    with pytest.raises(CycleInterrupted, match="before place: machine in Holding"):
        cycle.run_item(item.item_id)
    assert cycle.ledger.item("shirt-1").state is I.HELD and "to_box" not in cell.names()


# -- the put-back at a controlled stop ----------------------------------------------


def no_free_box(item_id):
    raise SupervisorError(f"no free box left for item {item_id} (2 boxes, all assigned)")


def stop_at_lift(cycle, cell):
    cell.on_call = lambda name: cycle.machine.command("stop") if name == "lift" and \
        cycle.machine.state is State.EXECUTE else None


def after(names, name):
    """The calls after the last ``name``."""
    return names[len(names) - names[::-1].index(name):]


@pytest.mark.parametrize("cause", ["no free box", "place not recorded", "carry refused"])
def test_a_stop_with_no_box_for_the_held_item_puts_it_back_where_it_was_picked(setup, cause):
    cycle, cell = setup(poses=[NEAR, NEAR], refuse_boxes={"box-shirt-1"} if cause == "carry refused" else (),
                        box_for=no_free_box if cause == "no free box" else None)
    if cause == "place not recorded":
        begin = cycle.ledger.begin_step

        def refuse_place(item_id, step, **kwargs):
            if step == "place":
                raise LedgerError("ledger write failed: database or disk is full")
            return begin(item_id, step, **kwargs)

        cycle.ledger.begin_step = refuse_place
    item = cycle.wait_arrival("shirt-1")
    stop_at_lift(cycle, cell)
    with pytest.raises(CycleInterrupted, match="before recognize: machine in Stopping"):
        cycle.run_item(item.item_id)  # put back, then the cycle rests at the next step
    record = cycle.ledger.item("shirt-1")
    assert record.state is I.AT_PICK and record.current_step is None and not cell.held
    put_back = [s for s in cycle.ledger.steps("shirt-1") if s.step == "put_back"]
    assert [(s.outcome, s.detail.split(":")[0]) for s in put_back] == [("ok", "put back on the belt at the pick station")]
    event = cycle.ledger.item_events("shirt-1")[-1]
    assert (event["from_state"], event["to_state"], event["step"]) == ("held", "at_pick", "put_back")
    # Down where it was picked, released there (blow-off, confirmed), lifted clear, parked.
    assert after(cell.names(), "valves_on") == (
        ["lift"] + (["to_box"] if cause == "carry refused" else [])
        + ["descend", "valves_off", "blow_off_on", "blow_off_off", "lift", "observe"])
    assert cell.seen("valves_off") == ("held", "put_back")  # recorded before the release
    assert cell.boxes_reached == []
    if cause == "carry refused":
        place = next(s for s in cycle.ledger.steps("shirt-1") if s.step == "place")
        assert place.outcome == "abandoned" and "out of reach" in place.detail
    # The next Start picks it again from the belt.
    assert [r.item_id for r in cycle.resumable()] == ["shirt-1"]


def test_a_put_back_item_is_picked_again_by_the_next_start(setup):
    cycle, cell = setup(poses=[NEAR, NEAR], refuse_boxes={"box-shirt-1"})
    stop_at_lift(cycle, cell)
    with pytest.raises(CycleInterrupted):
        cycle.run_item(cycle.wait_arrival("shirt-1").item_id)
    cell.on_call, cell.refuse_boxes = None, set()  # the box is reachable again
    cycle.machine = PackMLMachine(initial=State.EXECUTE)  # Stopped, Reset, Start
    assert cycle.run_item("shirt-1").state is I.PLACED
    assert cell.boxes_reached == ["box-shirt-1"]
    picks = [s.outcome for s in cycle.ledger.steps("shirt-1") if s.step == "pick"]
    assert picks == ["ok", "ok"]


def test_the_worker_puts_back_parks_and_rests_without_an_error(setup):
    cycle, cell = setup(poses=[NEAR], box_for=no_free_box)
    stop_at_lift(cycle, cell)
    worker = CycleWorker(cycle, poll_s=0.01).start()
    try:
        assert cycle.machine.wait_for([State.STOPPING], timeout_s=10)
        assert worker.wait_at_rest(10.0)
    finally:
        worker.stop()
    assert cycle.machine.state is State.STOPPING and worker.last_error == ""  # no Abort
    assert cycle.ledger.item(cycle.ledger.items()[-1].item_id).state is I.AT_PICK
    assert cell.names()[-1] == "observe" and not cell.held


def test_a_belt_moved_since_the_pick_puts_the_item_into_the_put_back_station(setup):
    cycle, cell = setup(poses=[NEAR], refuse_boxes={"box-shirt-1"}, settings={"put_back_station": "reject-tray"})
    cell.belt_mm = 1000.0
    cell.position_mm = lambda: cell.belt_mm
    item = cycle.wait_arrival("shirt-1")

    def stop_and_move_the_belt(name):
        if name == "lift" and cycle.machine.state is State.EXECUTE:
            cycle.machine.command("stop")
        if name == "to_box" and cell.belt_mm == 1000.0:
            cell.belt_mm += 35.0  # the spot it came from is no longer under the arm

    cell.on_call = stop_and_move_the_belt
    record = cycle.run_item(item.item_id)
    assert record.state is I.REJECTED and cell.boxes_reached == ["reject-tray"] and not cell.held
    assert record.reject_reason.startswith("put back into the put-back station reject-tray at the controlled stop")
    assert "descend" not in after(cell.names(), "valves_on")  # not onto the belt
    assert cell.names()[-1] == "observe"
    put_back = next(s for s in cycle.ledger.steps("shirt-1") if s.step == "put_back")
    assert put_back.outcome == "rejected"


def test_an_unmoved_belt_encoder_puts_the_item_back_on_the_belt(setup):
    cycle, cell = setup(poses=[NEAR], refuse_boxes={"box-shirt-1"}, settings={"put_back_station": "reject-tray"})
    cell.position_mm = lambda: 1000.0 + 0.4  # encoder noise, within the tolerance
    stop_at_lift(cycle, cell)
    with pytest.raises(CycleInterrupted):
        cycle.run_item(cycle.wait_arrival("shirt-1").item_id)
    assert cycle.ledger.item("shirt-1").state is I.AT_PICK and cell.boxes_reached == []


@pytest.mark.parametrize("belt", ["moved", "unreadable"])
def test_no_spot_on_the_belt_and_no_station_flags_the_item_and_aborts(setup, belt):
    cycle, cell = setup(poses=[NEAR], refuse_boxes={"box-shirt-1"})
    readings = iter([500.0, 620.0])

    def position():
        if belt == "unreadable" and cycle.machine.state is State.STOPPING:
            raise DriverTimeoutError("no reply from the conveyor drive within 0.5 s", device="conveyor")
        return next(readings)

    cell.position_mm = position
    stop_at_lift(cycle, cell)
    with pytest.raises(SupervisorError, match="not put back: the belt( moved 120.0 mm since the pick|"
                                              "'s position could not be read) and no put-back station"):
        cycle.run_item(cycle.wait_arrival("shirt-1").item_id)
    record = cycle.ledger.item("shirt-1")
    assert record.state is I.NEEDS_ATTENTION and record.attention_step == "place"
    assert record.attention_reason.startswith("carry to box-shirt-1 not done: refused")
    assert cell.held and after(cell.names(), "to_box") == []  # still in the pads: nothing more moved


def test_a_put_back_whose_release_is_not_confirmed_flags_the_item_and_the_worker_aborts(setup):
    cycle, cell = setup(poses=[NEAR], arrivals=1, release_ok=False, box_for=no_free_box)
    stop_at_lift(cycle, cell)
    with CycleWorker(cycle, poll_s=0.01) as worker:
        assert cycle.machine.wait_for([State.ABORTING], timeout_s=10)
    record = cycle.ledger.items()[-1]
    assert record.state is I.NEEDS_ATTENTION and record.attention_step == "put_back"
    assert "release not confirmed" in record.attention_reason and "put it back" not in record.attention_check
    assert "on the belt at the pick station" in record.attention_check
    assert "put back on the belt at the pick station: release not confirmed" in worker.last_error


def test_a_put_back_motion_fault_flags_the_item_and_raises(setup):
    cycle, cell = setup(poses=[NEAR], box_for=no_free_box)
    stop_at_lift(cycle, cell)
    descents = []

    def fault_on_the_way_down(name):
        if name == "lift" and cycle.machine.state is State.EXECUTE:
            cycle.machine.command("stop")
        if name == "descend":
            descents.append(name)
            if len(descents) == 2:
                raise DeviceFaultError("drive E1 following error", device="servo")

    cell.on_call = fault_on_the_way_down
    with pytest.raises(DeviceFaultError, match="E1 following error"):
        cycle.run_item(cycle.wait_arrival("shirt-1").item_id)
    record = cycle.ledger.item("shirt-1")
    assert record.state is I.NEEDS_ATTENTION and record.attention_step == "put_back"
    assert "put_back failed: servo: drive E1 following error" in record.attention_reason


def test_in_execute_a_refused_carry_still_flags_the_item_and_raises(setup):
    cycle, cell = setup(poses=[NEAR], refuse_boxes={"box-shirt-1"})
    with pytest.raises(SafetyRangeError, match="out of reach"):
        cycle.run_item(cycle.wait_arrival("shirt-1").item_id)
    record = cycle.ledger.item("shirt-1")
    assert record.state is I.NEEDS_ATTENTION and record.attention_step == "place"
    assert "descend" not in after(cell.names(), "lift")  # no put-back outside a controlled stop
