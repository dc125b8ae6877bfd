"""DigitalIO contract: the same tests for every backend (Modbus TCP, Modbus RTU over a pty),
each against the simulated coupler serving the plant's pneumatics and safety inputs."""

from __future__ import annotations

import threading
import time

import pytest

from drivers.errors import DriverTimeoutError, InvalidArgumentError, NotConnectedError
from drivers.io.base import DigitalIO
from sim_backends.plant.items import box_centre_mm

from .conftest import WATCHDOG_S


def test_is_a_digital_io_and_reads_the_healthy_idle_cell(io, plant):
    assert isinstance(io, DigitalIO)
    inputs = io.read_inputs()
    assert inputs.estop_healthy and inputs.door_closed
    assert inputs.vacuum == (False, False, False, False)
    assert not inputs.start_button and not inputs.reset_button
    assert inputs.air_pressure_ok == plant.pneumatics.pressure_ok
    assert set(inputs.signals) == set(io.input_names)
    assert io.read_outputs() == {name: False for name in io.output_names}


def test_valves_and_compressor_drive_the_pneumatics(io, plant):
    io.set_valves([1, 3], True)
    io.set_output("compressor", True)
    assert plant.pneumatics.valve_open == [True, False, True, False]
    assert plant.pneumatics.compressor_on
    outputs = io.read_outputs()
    assert outputs["valve_1"] and outputs["valve_3"] and not outputs["valve_2"] and outputs["compressor"]
    io.set_valves([1, 2, 3, 4], False)
    assert plant.pneumatics.valve_open == [False] * 4


def test_stack_light_and_buzzer_read_back(io, service):
    io.set_outputs({"light_green": True, "buzzer": True, "light_red": False})
    outputs = io.read_outputs()
    assert outputs["light_green"] and outputs["buzzer"] and not outputs["light_red"] and not outputs["light_amber"]
    assert service.datastore.lights["light_green"] is True


def test_unknown_output_and_bad_pads_are_refused_before_anything_is_written(io, plant):
    with pytest.raises(InvalidArgumentError, match="unknown output 'valve_9'; known: valve_1"):
        io.set_output("valve_9", True)
    with pytest.raises(InvalidArgumentError, match=r"pad numbers are 1\.\.4, got 5"):
        io.set_valves([1, 5], True)
    with pytest.raises(InvalidArgumentError, match="no pad given"):
        io.set_valves([], True)
    assert plant.pneumatics.valve_open == [False] * 4


def test_pressure_switch_follows_the_compressor_and_the_pressure_drop_fault(io, plant):
    with plant.lock:  # an empty tank, switch off
        plant.pneumatics.pressure_bar = 0.0
        plant.pneumatics.pressure_ok = False
    io.set_output("compressor", True)
    io.wait_inputs(lambda i: i.air_pressure_ok, 3.0, "air pressure OK")
    assert plant.pneumatics.pressure_bar >= plant.pneumatics.pressure_ok_on_bar
    plant.faults.inject("air_pressure_drop")
    io.wait_inputs(lambda i: not i.air_pressure_ok, 3.0, "air pressure low")
    assert plant.pneumatics.pressure_bar < plant.pneumatics.pressure_ok_off_bar


def _put_item_under_the_pads(plant, cloth):
    item = plant.items.load(cloth(200.0, 150.0, 20.0), x_mm=-700.0, y_mm=0.0)
    with plant.lock:
        plant.arm.move_to(-700.0, 0.0, item.top_z_mm - 2.0)  # cups pressed 2 mm into the cloth
    return item


def test_vacuum_builds_on_a_sealed_item_which_then_follows_the_pads(io, plant, cloth):
    item = _put_item_under_the_pads(plant, cloth)
    io.set_output("compressor", True)
    t0 = time.monotonic()
    io.set_valves([1, 2, 3, 4], True)
    inputs = io.wait_vacuum([1, 2, 3, 4], timeout_s=1.0)
    assert inputs.all_vacuum
    # τ = 70 ms plant time: 40 of 70 kPa takes ≈ 60 ms plant = 30 ms real at 2×.
    assert time.monotonic() - t0 < 0.5
    assert item.state == "held"
    box_x, box_y, _ = box_centre_mm(1)
    with plant.lock:
        plant.arm.move_to(box_x, box_y, -150.0)  # over box 1
    time.sleep(0.02)
    assert (item.x_mm, item.y_mm) == pytest.approx((box_x, box_y), abs=1e-6)
    io.set_valves([1, 2, 3, 4], False)
    io.set_output("blow_off", True)
    io.wait_vacuum([1, 2, 3, 4], timeout_s=1.0, present=False)
    io.set_output("blow_off", False)
    time.sleep(0.02)
    assert item.state == "in_box" and item.box == 1


def test_no_vacuum_without_an_item_and_the_wait_honours_its_timeout(io, plant):
    with plant.lock:
        plant.arm.move_to(-700.0, 0.0, -170.0)  # over the empty belt
    io.set_output("compressor", True)
    io.set_valves([1, 2, 3, 4], True)
    t0 = time.monotonic()
    with pytest.raises(DriverTimeoutError, match=r"vacuum on pad\(s\) 1, 2, 3, 4 not seen within 0.2 s"):
        io.wait_vacuum([1, 2, 3, 4], timeout_s=0.2)
    assert time.monotonic() - t0 < 0.2 + 0.1


def test_a_leaking_pad_loses_its_vacuum_switch(io, plant, cloth):
    item = _put_item_under_the_pads(plant, cloth)
    io.set_output("compressor", True)
    io.set_valves([1, 2, 3, 4], True)
    io.wait_vacuum([1, 2, 3, 4], timeout_s=1.0)
    plant.faults.inject("vacuum_leak", pad=2)
    inputs = io.wait_inputs(lambda i: not i.vacuum[1], 2.0, "vacuum lost on pad 2")
    assert inputs.vacuum == (True, False, True, True)
    assert item.state == "held"  # three pads still hold it


def test_safety_inputs_and_buttons_come_from_the_plant(io, plant):
    plant.safety.estop_healthy = False
    plant.safety.start_button = True
    inputs = io.read_inputs()
    assert not inputs.estop_healthy and inputs.start_button and inputs.door_closed
    plant.safety.estop_healthy = True
    plant.safety.start_button = False
    plant.faults.inject("door_open")
    inputs = io.read_inputs()
    assert inputs.estop_healthy and not inputs.door_closed
    plant.faults.clear("door_open")
    plant.safety.reset_button = True
    assert io.read_inputs().reset_button and io.read_inputs()["door_closed"]


def test_safe_state_sets_every_output_to_its_configured_value(make_io, plant):
    io = make_io(safe_state={"light_red": True})
    io.set_outputs({"valve_1": True, "compressor": True, "light_green": True})
    io.safe_state()
    outputs = io.read_outputs()
    assert outputs == {name: name == "light_red" for name in io.output_names}
    assert plant.pneumatics.valve_open == [False] * 4 and not plant.pneumatics.compressor_on


def test_the_keepalive_feeds_the_coupler_watchdog(make_io, plant, service):
    io = make_io(keepalive=True)
    io.set_valves([1], True)
    time.sleep(WATCHDOG_S * 2)  # the caller is silent; the keep-alive is not
    assert service.datastore.watchdog_trips == 0
    assert plant.pneumatics.valve_open[0]
    assert io.transport.keepalive_failures == 0


def test_without_traffic_the_coupler_watchdog_drops_the_outputs(make_io, plant, service):
    io = make_io(keepalive=False)
    io.set_outputs({"valve_1": True, "compressor": True, "light_green": True})
    deadline = time.monotonic() + WATCHDOG_S * 4
    while plant.pneumatics.valve_open[0] and time.monotonic() < deadline:
        time.sleep(0.02)
    assert service.datastore.watchdog_trips == 1
    assert not plant.pneumatics.valve_open[0] and not plant.pneumatics.compressor_on
    assert io.read_outputs() == {name: False for name in io.output_names}
    io.set_valves([1], True)  # writing again re-arms and sets outputs
    assert plant.pneumatics.valve_open[0]


def test_safe_state_can_keep_the_valves_of_a_held_item(io, plant):
    io.set_outputs({"valve_1": True, "valve_2": True, "compressor": True, "buzzer": True})
    io.safe_state(keep=("valve_1", "valve_2", "compressor"))
    outputs = io.read_outputs()
    assert outputs["valve_1"] and outputs["valve_2"] and outputs["compressor"] and not outputs["buzzer"]
    with pytest.raises(InvalidArgumentError, match="unknown output 'valve_7'"):
        io.safe_state(keep=("valve_7",))


def test_construction_is_cheap_and_connect_starts_the_keepalive(make_io, plant):
    before = set(threading.enumerate())
    io = make_io(keepalive=True)
    assert set(threading.enumerate()) == before  # no thread, no link until connect() or a request
    assert not io.transport.keepalive_running
    io.connect()  # proves the coupler answers
    assert io.transport.keepalive_running and io.transport.links_opened == 1
    io.close()
    assert not io.transport.keepalive_running
    with pytest.raises(NotConnectedError, match="closed"):
        io.read_inputs()


def test_the_context_manager_connects_and_closes(make_io):
    with make_io(keepalive=True) as io:
        assert io.transport.keepalive_running
        assert io.read_inputs().estop_healthy in (True, False)
    assert not io.transport.keepalive_running
