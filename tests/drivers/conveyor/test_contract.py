"""ConveyorDriver contract: the same tests for every backend (Modbus TCP, Modbus RTU over a pty),
each against the simulated drive serving the plant's belt."""

from __future__ import annotations

import threading
import time

import pytest

from drivers.errors import DeviceFaultError, DriverTimeoutError, InvalidArgumentError, MotionAbortedError, NotConnectedError
from drivers.conveyor.base import ConveyorDriver
from drivers.conveyor.codec import FAULT_CODES


def test_is_a_conveyor_driver_and_reports_the_idle_drive(conveyor, plant):
    assert isinstance(conveyor, ConveyorDriver)
    status = conveyor.status()
    assert not status.running and not status.fault and status.remote_enabled
    assert status.speed_mm_s == 0
    assert status.position_mm == pytest.approx(plant.belt.position_mm, abs=0.1)
    assert conveyor.faults() == ()
    assert set(conveyor.photo_eyes()) == {"entry", "model_station", "pick_station", "belt_end"}


def test_start_reaches_the_set_speed_and_stop_ramps_down(conveyor, plant):
    conveyor.start(150.0)
    deadline = time.monotonic() + 2.0
    while not (status := conveyor.status()).at_speed:
        assert time.monotonic() < deadline, f"never at speed: {status}"
        time.sleep(0.01)
    assert status.running and status.speed_mm_s == pytest.approx(150.0, abs=2)
    assert plant.belt.speed_setpoint_mm_s == 150.0
    conveyor.stop()
    final = conveyor.wait_stopped(timeout_s=2.0)
    assert not final.running and final.speed_mm_s == 0


def test_reverse_runs_the_belt_backwards(conveyor, plant):
    before = conveyor.status().position_counts
    conveyor.start(100.0, reverse=True)
    time.sleep(0.2)
    status = conveyor.status()
    conveyor.stop()
    conveyor.wait_stopped(2.0)
    assert status.speed_mm_s < 0
    assert plant.belt.position_mm < 0
    assert status.position_counts != before


@pytest.mark.parametrize("distance_mm", [80.0, -60.0])
def test_index_moves_the_belt_by_the_distance_and_stops(conveyor, plant, distance_mm):
    start = plant.belt.position_mm
    moved = conveyor.index(distance_mm, speed_mm_s=200.0, timeout_s=5.0)
    # Stop point predicted from the braking distance and the last loop's travel:
    # a few mm, more only if this process is descheduled while the belt runs.
    assert moved == pytest.approx(distance_mm, abs=6.0)
    assert plant.belt.position_mm - start == pytest.approx(moved, abs=0.2)
    assert not conveyor.status().running
    assert plant.belt.speed_mm_s == 0


def test_index_that_cannot_finish_times_out_within_its_timeout_and_stops_the_belt(conveyor, plant):
    t0 = time.monotonic()
    with pytest.raises(DriverTimeoutError, match="index of 5000 mm not done"):
        conveyor.index(5000.0, speed_mm_s=100.0, timeout_s=0.3)
    assert time.monotonic() - t0 < 0.3 + 0.25
    assert not plant.belt.run


def test_a_stop_from_another_thread_ends_an_index_at_once_not_at_its_timeout(conveyor, plant):
    outcome = {}

    def index():
        try:
            conveyor.index(5000.0, speed_mm_s=100.0, timeout_s=20.0)
        except Exception as err:  # noqa: BLE001 - the test inspects it
            outcome["error"] = err

    worker = threading.Thread(target=index)
    worker.start()
    try:
        deadline = time.monotonic() + 5.0
        while plant.belt.speed_mm_s < 50.0 and time.monotonic() < deadline:
            time.sleep(0.01)
        conveyor.stop()  # as an interlock's Abort does
    finally:
        worker.join(timeout=25.0)
    assert not worker.is_alive()
    error = outcome.get("error")
    assert isinstance(error, MotionAbortedError), error
    assert "index of 5000 mm interrupted by a stop command" in str(error)
    assert not plant.belt.run


def test_speed_outside_the_range_is_refused_before_anything_is_written(conveyor, plant):
    with pytest.raises(InvalidArgumentError, match=r"speed_mm_s=900 outside 0\.\.500 mm/s"):
        conveyor.set_speed(900)
    with pytest.raises(InvalidArgumentError, match="finite"):
        conveyor.set_speed(float("nan"))
    assert plant.belt.speed_setpoint_mm_s == 0


def test_rising_and_falling_photo_eye_edges_locate_the_item(conveyor, plant, cloth):
    plant.items.load(cloth(200.0, 100.0), y_mm=-1480.0)
    s_at_load = plant.belt.position_mm
    conveyor.start(200.0)
    try:
        rising = conveyor.wait_photo_eye("entry", "rising", timeout_s=3.0)
        falling = conveyor.wait_photo_eye("entry", "falling", timeout_s=3.0)
    finally:
        conveyor.stop()
    # The item rides the belt: y = y_at_load + (s - s_at_load), s from the returned status.
    y_at_rising = -1480.0 + rising.position_mm - s_at_load
    y_at_falling = -1480.0 + falling.position_mm - s_at_load
    # Leading edge (y + 50) reached the beam at -1400; seen late by at most a poll and two
    # reads (≈ 15 ms at 200 mm/s = 3 mm; 10 mm allows for a loaded machine), never early.
    assert -1400.0 <= y_at_rising + 50 <= -1400.0 + 10.0
    assert -1400.0 <= y_at_falling - 50 <= -1400.0 + 10.0


def test_an_edge_needs_the_opposite_level_first(conveyor, plant, cloth):
    plant.items.load(cloth(200.0, 100.0), y_mm=-1400.0)  # already blocking the entry beam
    time.sleep(0.02)
    assert conveyor.photo_eyes()["entry"] is True
    with pytest.raises(DriverTimeoutError, match="no rising edge of photo-eye 'entry' within 0.2 s"):
        conveyor.wait_photo_eye("entry", "rising", timeout_s=0.2)


def test_waiting_for_an_edge_never_blocks_beyond_its_timeout(conveyor):
    t0 = time.monotonic()
    with pytest.raises(DriverTimeoutError):
        conveyor.wait_photo_eye("pick_station", "rising", timeout_s=0.25)
    assert 0.2 <= time.monotonic() - t0 < 0.25 + 0.1


def test_unknown_photo_eye_and_edge_are_input_errors(conveyor):
    with pytest.raises(InvalidArgumentError, match="unknown photo-eye 'exit'; known: entry, model_station"):
        conveyor.wait_photo_eye("exit")
    with pytest.raises(InvalidArgumentError, match="edge must be"):
        conveyor.wait_photo_eye("entry", edge="up")


def test_a_drive_fault_is_reported_blocks_start_and_resets(conveyor, plant):
    with plant.lock:
        plant.belt.trip(3)
    (fault,) = conveyor.faults()
    assert fault.code == 3 and fault.description == FAULT_CODES[3]
    with pytest.raises(DeviceFaultError, match=r"fault 3 \(belt slip"):
        conveyor.start(100.0)
    assert not plant.belt.run
    conveyor.reset_fault()
    assert conveyor.faults() == ()
    conveyor.start(100.0)
    assert conveyor.status().running
    conveyor.stop()


def test_a_fault_whose_cause_persists_is_not_cleared_by_reset(conveyor, plant):
    plant.faults.inject("drive_fault", target="conveyor", code=2)
    time.sleep(0.02)
    with pytest.raises(DeviceFaultError, match=r"fault 2 \(motor overtemperature\) persists after fault reset"):
        conveyor.reset_fault(timeout_s=0.5)
    plant.faults.clear("drive_fault")
    conveyor.reset_fault()
    assert conveyor.faults() == ()


def test_estop_stops_the_belt_with_safe_torque_off(conveyor, plant):
    conveyor.start(200.0)
    time.sleep(0.1)
    plant.safety.estop_healthy = False
    try:
        status = conveyor.wait_stopped(timeout_s=2.0)
        assert status.fault and status.fault_code == 6
        with pytest.raises(DeviceFaultError, match="safe torque off"):
            conveyor.reset_fault(timeout_s=0.5)
    finally:
        plant.safety.estop_healthy = True
    conveyor.reset_fault()
    assert not conveyor.status().fault


def test_start_needs_remote_mode(conveyor, plant):
    plant.belt.remote_enabled = False
    with pytest.raises(DeviceFaultError, match="not in remote mode"):
        conveyor.start(100.0)
    assert not plant.belt.run


# -- edges the host does not see: the drive's edge counters and its stop at a photo-eye ----------

def _leading_edge_y(plant) -> float:
    item = plant.items.on_belt()[0]
    return item.y_mm + item.footprint_half_extent_y_mm()


def test_run_to_photo_eye_stops_the_item_at_the_beam(conveyor, plant, cloth):
    plant.items.load(cloth(200.0, 100.0), y_mm=-1200.0)
    status = conveyor.run_to_photo_eye("model_station", 200.0, timeout_s=5.0)
    conveyor.wait_stopped(2.0)
    # The drive stopped on the edge itself: the leading edge stands past the beam by
    # at most the braking distance v²/2a = 200²/2000 = 20 mm (and a 2 ms plant step).
    assert -900.0 <= _leading_edge_y(plant) <= -900.0 + 20.0 + 1.0
    assert plant.belt.stops_at_eye == 1 and plant.belt.stop_at_eye is None
    assert not plant.belt.run and status.position_mm == pytest.approx(plant.belt.position_mm, abs=25.0)


def test_an_edge_between_two_polls_is_still_seen_and_the_belt_stops_at_it(make_driver, plant, cloth):
    # One poll a second; a 60 mm item at 300 mm/s blocks the beam for 0.2 s, so the beam's
    # level is read blocked at most once in five runs: the counter and the drive's stop decide.
    conveyor = make_driver(poll_period_s=1.0, comm_timeout_s=None)
    plant.items.load(cloth(60.0, 60.0), y_mm=-1150.0)
    t0 = time.monotonic()
    conveyor.run_to_photo_eye("model_station", 300.0, timeout_s=5.0)
    assert time.monotonic() - t0 < 2.5  # seen at the first poll after the edge
    conveyor.wait_stopped(2.0)
    assert -900.0 <= _leading_edge_y(plant) <= -900.0 + 45.0 + 1.0  # 300²/2000 = 45 mm
    assert plant.belt.edge_counts["model_station"] == 1


def test_wait_photo_eye_counts_an_edge_whose_beam_cleared_before_the_poll(make_driver, plant, cloth):
    conveyor = make_driver(poll_period_s=1.0, comm_timeout_s=None)
    plant.items.load(cloth(60.0, 60.0), y_mm=-1500.0)
    conveyor.start(400.0)
    try:
        conveyor.wait_photo_eye("entry", "rising", timeout_s=3.0)
        # By the time the edge was read the item had crossed the entry beam entirely
        # (0.15 s blocked at 400 mm/s): a level poll would have waited for ever.
    finally:
        conveyor.stop()
    assert plant.belt.edge_counts["entry"] == 1


def test_a_run_after_an_interrupted_run_to_photo_eye_is_not_stopped_at_the_eye(conveyor, plant, cloth):
    with pytest.raises(DriverTimeoutError, match="no item at photo-eye 'model_station' within 0.2 s"):
        conveyor.run_to_photo_eye("model_station", 100.0, timeout_s=0.2)
    assert not plant.belt.run and plant.belt.stop_at_eye is None  # disarmed after the timeout
    plant.belt.stop_at_eye = "model_station"  # as if that write had been lost (or the process killed)
    plant.items.load(cloth(60.0, 60.0), y_mm=-960.0)
    moved = conveyor.index(150.0, speed_mm_s=200.0, timeout_s=5.0)
    assert moved == pytest.approx(150.0, abs=6.0)  # not cut short at the model station's edge
    assert plant.belt.edge_counts["model_station"] == 1 and plant.belt.stops_at_eye == 0


def test_a_drive_without_counters_or_stop_is_polled_by_level(make_driver, plant, cloth):
    from drivers.conveyor.config import ConveyorRegisterMap

    conveyor = make_driver(register_map=ConveyorRegisterMap(edge_counts=None, stop_at_eye=None))
    plant.items.load(cloth(200.0, 100.0), y_mm=-1200.0)
    conveyor.run_to_photo_eye("model_station", 200.0, timeout_s=5.0)
    conveyor.wait_stopped(2.0)
    assert plant.belt.stops_at_eye == 0  # the driver stopped it, one poll and a write late
    assert -900.0 <= _leading_edge_y(plant) <= -900.0 + 20.0 + 15.0


def test_the_drive_refuses_a_stop_at_a_photo_eye_it_does_not_have(conveyor, plant):
    with pytest.raises(DeviceFaultError, match="exception"):
        conveyor.transport.write_registers(conveyor.config.register_map.stop_at_eye, [9])
    assert plant.belt.stop_at_eye is None


def test_run_to_photo_eye_checks_its_arguments_before_anything_is_written(conveyor, plant):
    with pytest.raises(InvalidArgumentError, match="unknown photo-eye 'exit'"):
        conveyor.run_to_photo_eye("exit", 100.0)
    with pytest.raises(InvalidArgumentError, match="must be > 0 to run to a photo-eye"):
        conveyor.run_to_photo_eye("entry", 0.0)
    assert plant.belt.speed_setpoint_mm_s == 0 and not plant.belt.run


def test_a_drive_that_lacks_the_registers_says_which_setting_to_change(make_driver, plant):
    from drivers.conveyor.config import ConveyorRegisterMap

    no_counters = make_driver(register_map=ConveyorRegisterMap(edge_counts=20))
    with pytest.raises(DeviceFaultError, match=r"refuses register_map.edge_counts=20 \(set edge_counts: null"):
        no_counters.wait_photo_eye("entry", timeout_s=0.5)
    no_counters.close()  # one master on an RTU line
    no_stop = make_driver(register_map=ConveyorRegisterMap(stop_at_eye=30))
    with pytest.raises(DeviceFaultError, match=r"refuses register_map.stop_at_eye=30 \(set stop_at_eye: null"):
        no_stop.start(100.0)
    assert not plant.belt.run


def test_construction_is_cheap_and_connect_proves_the_drive(make_driver):
    before = set(threading.enumerate())
    conveyor = make_driver()
    assert set(threading.enumerate()) == before and conveyor.transport.links_opened == 0
    conveyor.connect()
    assert conveyor.transport.links_opened == 1
    assert not conveyor.transport.keepalive_running  # only while the belt is commanded to run
    conveyor.close()
    with pytest.raises(NotConnectedError, match="closed"):
        conveyor.status()


def test_the_context_manager_connects_and_closes(make_driver):
    with make_driver() as conveyor:
        assert conveyor.transport.links_opened == 1
    with pytest.raises(NotConnectedError, match="closed"):
        conveyor.status()
