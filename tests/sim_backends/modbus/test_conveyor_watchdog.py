"""The simulated drive's communication-loss watchdog, driven by a raw pymodbus client (no
cellctl driver): it counts plant time, restarts only on answers that go out intact, ramps
the belt to a stop and latches fault 0x7520 until a fault reset; 0 = off."""

from __future__ import annotations

import time

import pytest
from pymodbus.client import ModbusTcpClient

from drivers.conveyor.config import ConveyorConfig
from sim_backends.clock import SimClock
from sim_backends.modbus import start_conveyor_server
from sim_backends.plant import Plant
from sim_backends.plant.belt import FAULT_COMMUNICATION_LOSS, Belt

MAP = ConveyorConfig().register_map
RUN = 1 << MAP.control_bits.run
FAULT_RESET = 1 << MAP.control_bits.fault_reset


def wait_until(condition, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(0.005)
    return condition()


@pytest.fixture
def make_cell():
    """``make_cell(speed)`` → (plant, TCP service), both stopped after the test."""
    made = []

    def make(speed: float = 1.0):
        plant = Plant(SimClock(speed=speed))
        plant.add("belt", Belt())
        plant.start()
        made.append(plant)
        service = start_conveyor_server(plant, ConveyorConfig(), transport="tcp")
        made.append(service)
        return plant, service

    yield make
    for thing in reversed(made):
        thing.close() if hasattr(thing, "close") else thing.stop()


@pytest.fixture
def client_for():
    clients = []

    def make(service, timeout_s: float = 0.5) -> ModbusTcpClient:
        client = ModbusTcpClient("127.0.0.1", port=service.port, timeout=timeout_s, retries=0)
        assert client.connect()
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.close()


def run_belt(client, comm_timeout_counts: int, speed_mm_s: int = 100) -> None:
    for address, value in ((MAP.comm_timeout, comm_timeout_counts), (MAP.speed_setpoint, speed_mm_s), (MAP.control_word, RUN)):
        assert not client.write_register(address, value, device_id=1).isError()


def test_a_client_that_runs_the_belt_and_disappears_is_stopped_and_the_fault_latched(make_cell, client_for):
    plant, service = make_cell()
    client = client_for(service)
    run_belt(client, 30)  # 0.3 s
    assert wait_until(lambda: plant.belt.speed_mm_s == 100, 1.0)
    client.close()  # gone without a stop
    assert wait_until(lambda: plant.belt.fault, 2.0)
    # From the last answer (the run command's) to the trip: not before the 0.3 s.
    assert 0.3 <= plant.time_s - plant.belt.last_communication_s <= 0.3 + 0.25  # upper: this thread's latency
    tripped_at = plant.belt.position_mm
    assert wait_until(lambda: plant.belt.speed_mm_s == 0, 1.0)
    # Ramp stop at the drive's acceleration (1000 mm/s²): v²/2a = 5 mm, not the 4× coast of a trip.
    assert plant.belt.position_mm - tripped_at == pytest.approx(5.0, abs=1.0)
    other = client_for(service)
    status, fault_code = (other.read_input_registers(a, count=1, device_id=1).registers[0] for a in (MAP.status_word, MAP.fault_code))
    assert fault_code == FAULT_COMMUNICATION_LOSS == 0x7520
    assert status >> MAP.status_bits.fault & 1 and not status >> MAP.status_bits.running & 1
    # A rising edge of the fault-reset bit clears it: communication is back.
    other.write_register(MAP.control_word, FAULT_RESET, device_id=1)
    other.write_register(MAP.control_word, 0, device_id=1)
    assert wait_until(lambda: not plant.belt.fault, 1.0)
    assert other.read_input_registers(MAP.fault_code, count=1, device_id=1).registers[0] == 0


def test_answered_polls_keep_the_belt_running_and_dropped_answers_do_not(make_cell, client_for):
    plant, service = make_cell()
    client = client_for(service, timeout_s=0.05)
    run_belt(client, 30)
    end = time.monotonic() + 1.0  # over three watchdog periods of polling every 20 ms
    while time.monotonic() < end:
        assert not client.read_input_registers(MAP.status_word, count=1, device_id=1).isError()
        time.sleep(0.02)
    assert plant.belt.running and plant.belt.comm_loss_trips == 0
    requests = service.datastore.requests
    plant.faults.inject("modbus_drop", target="conveyor")
    end = time.monotonic() + 1.0
    while time.monotonic() < end and not plant.belt.fault:
        try:
            client.read_input_registers(MAP.status_word, count=1, device_id=1)
        except Exception:  # no answer: the pymodbus client gives up after its timeout
            pass
        time.sleep(0.02)
    assert service.datastore.requests > requests  # the requests did arrive ...
    assert plant.belt.fault_code == FAULT_COMMUNICATION_LOSS  # ... but unanswered ones do not count
    plant.faults.clear("modbus_drop")


def test_the_watchdog_counts_plant_time(make_cell, client_for):
    plant, service = make_cell(speed=4.0)
    client = client_for(service)
    run_belt(client, 100)  # 1.0 plant s = 0.25 real s at K = 4
    client.close()
    started = time.monotonic()
    assert wait_until(lambda: plant.belt.fault, 2.0)
    assert time.monotonic() - started < 0.7  # well before 1.0 real second


def test_zero_is_off_the_factory_default(make_cell, client_for):
    plant, service = make_cell(speed=4.0)
    client = client_for(service)
    assert client.read_holding_registers(MAP.comm_timeout, count=1, device_id=1).registers == [0]
    run_belt(client, 0)
    client.close()
    time.sleep(0.5)  # 2 plant s of silence
    assert plant.belt.running and not plant.belt.fault
