"""The drive's communication-loss watchdog as the driver sets and feeds it (TCP and RTU):
written on connect, after a reconnect and with every run command; the keep-alive holds the
belt running between calls; a driver gone without stop(), or a stop lost on the link, ends
with the belt stopped by the drive and fault 0x7520 latched until reset_fault()."""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path

import pytest

from drivers.errors import DeviceFaultError, DriverError
from drivers.conveyor.codec import FAULT_COMMUNICATION_LOSS, comm_timeout_to_counts
from drivers.conveyor.config import ConveyorConfig, ConveyorRegisterMap
from drivers.conveyor.modbus import ModbusConveyor
from sim_backends.clock import SimClock
from sim_backends.modbus import start_conveyor_server
from sim_backends.plant import Plant
from sim_backends.plant.belt import FAULT_COMMUNICATION_LOSS as PLANT_FAULT_COMMUNICATION_LOSS
from sim_backends.plant.belt import Belt

COMM_TIMEOUT_S = 0.3  # short, so that the tests are; the keep-alive default (0.05 s) fits 6 times
PROTOCOLS = Path(__file__).resolve().parents[3] / "docs" / "protocols.md"


def wait_until(condition, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


def keepalive_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name.endswith("-keepalive") and "conveyor" in t.name]


def test_the_driver_and_the_simulated_drive_agree_on_the_fault_code():
    assert FAULT_COMMUNICATION_LOSS == PLANT_FAULT_COMMUNICATION_LOSS == 0x7520


def test_the_register_and_the_fault_are_documented():
    text = PROTOCOLS.read_text()
    address = ConveyorRegisterMap().comm_timeout
    assert re.search(rf"\| holding \| {address} \| comm timeout \| .*10 ms.*0 = off", text)
    assert "0x7520" in text and "communication loss" in text


def test_comm_timeout_is_written_on_connect_and_after_a_reconnect(make_driver, service, plant):
    conveyor = make_driver(comm_timeout_s=0.7)
    register = conveyor.config.register_map.comm_timeout
    assert plant.belt.comm_timeout_s == 0  # the drive's factory default: off
    conveyor.status()  # the first answer of a new link
    assert service.datastore.holding[register] == 70
    assert plant.belt.comm_timeout_s == pytest.approx(0.7)
    # The drive is power-cycled: the link drops and the parameter is back to 0.
    service.stop_serving()
    with plant.lock:
        service.datastore.holding[register] = 0
        plant.belt.comm_timeout_s = 0.0
    with pytest.raises(DriverError):
        conveyor.status()
    service.resume_serving()
    assert wait_until(lambda: _answers(conveyor), 3.0)
    assert service.datastore.holding[register] == 70
    assert plant.belt.comm_timeout_s == pytest.approx(0.7)


def _answers(conveyor) -> bool:
    try:
        conveyor.status()
        return True
    except DriverError:
        return False


def test_every_run_command_writes_comm_timeout(conveyor, service, plant):
    conveyor.status()
    with plant.lock:
        plant.belt.comm_timeout_s = 0.0  # changed behind the driver's back, same link
    conveyor.start(50.0)
    assert plant.belt.comm_timeout_s == pytest.approx(conveyor.config.comm_timeout_s)
    conveyor.stop()
    conveyor.wait_stopped(2.0)


def test_the_keepalive_holds_the_belt_running_past_several_timeouts(make_driver, plant):
    conveyor = make_driver(comm_timeout_s=COMM_TIMEOUT_S)
    conveyor.start(100.0)
    assert len(keepalive_threads()) == 1
    time.sleep(4 * COMM_TIMEOUT_S)  # no call of the caller's: only the keep-alive talks
    assert plant.belt.running and plant.belt.comm_loss_trips == 0
    conveyor.stop()
    assert not conveyor.wait_stopped(2.0).fault


def test_a_driver_closed_without_stop_leaves_the_belt_to_the_watchdog(make_driver, plant):
    conveyor = make_driver(comm_timeout_s=COMM_TIMEOUT_S)
    conveyor.start(100.0)
    assert plant.belt.running
    conveyor.close()
    assert not keepalive_threads()
    assert wait_until(lambda: plant.belt.fault, 3.0), "the drive did not notice the lost controller"
    assert COMM_TIMEOUT_S <= plant.time_s - plant.belt.last_communication_s <= COMM_TIMEOUT_S + 0.25
    assert wait_until(lambda: plant.belt.speed_mm_s == 0, 1.0)
    assert plant.belt.comm_loss_trips == 1
    # A new controller finds the fault, resets it and runs again.
    fresh = make_driver(comm_timeout_s=COMM_TIMEOUT_S)
    (fault,) = fresh.faults()
    assert fault.code == FAULT_COMMUNICATION_LOSS and "communication loss" in str(fault)
    with pytest.raises(DeviceFaultError, match="communication loss"):
        fresh.start(100.0)
    fresh.reset_fault()
    assert fresh.faults() == ()
    fresh.start(100.0)
    assert wait_until(lambda: plant.belt.running, 1.0)
    fresh.stop()
    fresh.wait_stopped(2.0)


def test_a_stop_lost_on_the_link_is_backed_by_the_watchdog(make_driver, service, plant):
    conveyor = make_driver(comm_timeout_s=COMM_TIMEOUT_S)
    conveyor.start(100.0)
    service.stop_serving()  # the link is gone: the stop request never reaches the drive
    with pytest.raises(DriverError):
        conveyor.stop()
    # The drive never saw the stop, and the keep-alive has ended: the drive's watchdog stops the belt.
    assert wait_until(lambda: plant.belt.fault_code == FAULT_COMMUNICATION_LOSS and plant.belt.speed_mm_s == 0, 3.0)
    assert plant.belt.comm_loss_trips == 1
    service.resume_serving()
    assert wait_until(lambda: _answers(conveyor), 3.0)
    conveyor.reset_fault()
    assert not conveyor.status().fault


def test_a_dropped_stop_answer_still_stops_the_belt_without_a_fault(make_driver, plant):
    conveyor = make_driver(comm_timeout_s=COMM_TIMEOUT_S)
    conveyor.start(100.0)
    plant.faults.inject("modbus_drop", target="conveyor")  # the request arrives, its answer is lost
    with pytest.raises(DriverError):
        conveyor.stop()
    assert wait_until(lambda: plant.belt.speed_mm_s == 0, 2.0)
    assert plant.belt.comm_loss_trips == 0  # the run bit was cleared: nothing for the watchdog to do
    plant.faults.clear("modbus_drop")


def test_null_leaves_the_drive_watchdog_alone(make_driver, service, plant):
    conveyor = make_driver(comm_timeout_s=None)
    conveyor.start(50.0)
    assert service.datastore.holding[conveyor.config.register_map.comm_timeout] == 0
    assert not keepalive_threads()
    conveyor.stop()
    conveyor.wait_stopped(2.0)


def test_a_drive_without_the_register_refuses_to_run_with_a_clear_error(make_driver, plant):
    conveyor = make_driver(register_map={"comm_timeout": 9})
    with pytest.raises(DeviceFaultError) as caught:
        conveyor.start(50.0)
    message = str(caught.value)
    assert "exception 2 (ILLEGAL DATA ADDRESS)" in message and "comm_timeout_s: null" in message
    assert "register_map.comm_timeout=9" in message
    assert not plant.belt.run


def test_the_keepalive_holds_the_belt_at_4x_real_time_with_the_sim_run_timeout():
    """`sim run` relaxes comm_timeout_s to 2.0 (plant) s: at K = 4 that is 0.5 real s, ten
    default keep-alive periods (0.05 s).  K = 8 and more: bench/conveyor_keepalive.py (a host
    stall, not the driver, sets that limit, so it is measured, not asserted)."""
    plant = Plant(SimClock(speed=4.0))
    plant.add("belt", Belt())
    plant.start()
    try:
        with start_conveyor_server(plant, ConveyorConfig(), transport="tcp") as service:
            conveyor = ModbusConveyor(ConveyorConfig(backend="modbus-tcp", url=service.url, comm_timeout_s=2.0))
            try:
                conveyor.start(100.0)
                time.sleep(1.5)  # 6 plant seconds, 3 watchdog periods
                assert plant.belt.running and plant.belt.comm_loss_trips == 0
                conveyor.stop()
            finally:
                conveyor.close()
    finally:
        plant.stop()


def test_comm_timeout_counts_are_the_documented_scale():
    assert comm_timeout_to_counts(ConveyorConfig().comm_timeout_s) == 50
