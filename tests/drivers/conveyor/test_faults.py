"""Link and device faults become the DriverError tree, within the caller's timeout, and the
driver works again when the device comes back.  Same tests for TCP and RTU."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from drivers.errors import DeviceFaultError, DriverError, DriverTimeoutError, NotConnectedError, ProtocolError
from sim_backends.modbus import start_conveyor_server
from drivers.conveyor.config import ConveyorConfig

# timeout_s 0.2 × (retries 1 + 1) attempts, plus scheduling slack on a shared 2-core machine
WORST_CASE_S = 0.4 + 0.2


def _timed(call):
    t0 = time.monotonic()
    try:
        call()
    except DriverError as err:
        return err, time.monotonic() - t0
    raise AssertionError("no DriverError raised")


def test_an_exception_reply_is_a_device_fault_naming_the_code(conveyor, plant):
    plant.faults.inject("modbus_exception", target="conveyor", code=2)
    err, elapsed = _timed(conveyor.status)
    assert type(err) is DeviceFaultError
    assert "read input registers 0..4: device 1 answered Modbus exception 2 (ILLEGAL DATA ADDRESS)" in str(err)
    assert elapsed < WORST_CASE_S
    plant.faults.clear("modbus_exception")
    assert not conveyor.status().fault


def test_the_drive_refuses_a_setpoint_above_its_maximum(make_driver, plant):
    conveyor = make_driver(max_speed_mm_s=1000.0)  # the driver allows it, the drive (500 mm/s) does not
    with pytest.raises(DeviceFaultError, match=r"write holding registers 1\.\.1: .*exception 3 \(ILLEGAL DATA VALUE\)"):
        conveyor.set_speed(800.0)
    assert plant.belt.speed_setpoint_mm_s == 0


def test_dropped_replies_are_a_timeout_within_the_bound(conveyor, plant):
    plant.faults.inject("modbus_drop", target="conveyor")
    err, elapsed = _timed(conveyor.status)
    assert type(err) is DriverTimeoutError
    assert "no answer from device 1" in str(err)
    assert elapsed < WORST_CASE_S
    plant.faults.clear("modbus_drop")
    assert conveyor.status().remote_enabled


def test_a_call_of_several_requests_shares_one_bound(conveyor, plant):
    plant.faults.inject("modbus_drop", target="conveyor")
    err, elapsed = _timed(lambda: conveyor.start(100.0))  # 4 requests, one deadline
    assert type(err) is DriverTimeoutError and elapsed < WORST_CASE_S
    plant.faults.clear("modbus_drop")


def test_a_late_reply_is_a_timeout_and_is_never_taken_for_the_next_answer(conveyor, plant):
    # 0.5 s is later than both attempts (2 × 0.2 s): both answers come after the call gave up.
    plant.faults.inject("modbus_delay", target="conveyor", delay_s=0.5)
    err, elapsed = _timed(conveyor.photo_eyes)
    assert type(err) is DriverTimeoutError and elapsed < WORST_CASE_S
    plant.faults.clear("modbus_delay")
    time.sleep(0.85 - elapsed)  # both late answers are on the wire (or in the pty) by now
    with plant.lock:
        plant.belt.position_mm = 123.4
    assert conveyor.status().position_mm == pytest.approx(123.4, abs=0.1)
    assert set(conveyor.photo_eyes()) == {"entry", "model_station", "pick_station", "belt_end"}


def test_garbage_bytes_are_a_protocol_error(conveyor, plant):
    plant.faults.inject("modbus_garbage", target="conveyor")
    err, elapsed = _timed(conveyor.status)
    assert type(err) is ProtocolError
    assert "are not a valid Modbus" in str(err) and "de ad" in str(err)
    assert elapsed < WORST_CASE_S
    plant.faults.clear("modbus_garbage")
    assert not conveyor.status().running


def test_a_disconnected_device_is_reported_and_the_driver_reconnects(conveyor, plant, backend):
    assert conveyor.status() is not None
    plant.faults.inject("modbus_disconnect", target="conveyor")
    time.sleep(0.05)  # the server notices within one monitor period
    err, elapsed = _timed(conveyor.status)
    # TCP sees the connection refused; an RTU device that is gone is silent on the line.
    expected = NotConnectedError if backend == "modbus-tcp" else DriverTimeoutError
    assert type(err) is expected, err
    assert elapsed < WORST_CASE_S
    plant.faults.clear("modbus_disconnect")
    deadline = time.monotonic() + 2.0
    while True:
        try:
            assert conveyor.status().remote_enabled
            break
        except DriverError:
            assert time.monotonic() < deadline, "the driver did not reconnect"
            time.sleep(0.05)


def test_stopping_and_restarting_the_device_on_the_same_port(conveyor, service, backend):
    url = service.url
    conveyor.status()
    service.stop_serving()
    err, elapsed = _timed(conveyor.status)
    assert type(err) is (NotConnectedError if backend == "modbus-tcp" else DriverTimeoutError)
    assert elapsed < WORST_CASE_S
    service.resume_serving()
    assert service.url == url
    assert conveyor.status().remote_enabled


def test_a_new_server_on_the_same_tcp_port_is_found_again(plant, backend):
    if backend != "modbus-tcp":
        pytest.skip("a pty is not a port that a new server can take over; stop/resume covers RTU")
    from drivers.conveyor.modbus import ModbusConveyor

    first = start_conveyor_server(plant, ConveyorConfig(), transport="tcp")
    port = first.port
    driver = ModbusConveyor(ConveyorConfig(backend="modbus-tcp", url=first.url, timeout_s=0.2))
    try:
        driver.status()
        first.close()
        with pytest.raises(NotConnectedError, match=f"cannot connect to tcp://127.0.0.1:{port}"):
            driver.status()
        second = start_conveyor_server(plant, ConveyorConfig(), transport="tcp", port=port)
        try:
            assert driver.status().remote_enabled
        finally:
            second.close()
    finally:
        driver.close()
        first.close()


def test_a_closed_driver_says_so(conveyor):
    conveyor.close()
    with pytest.raises(NotConnectedError, match="is closed"):
        conveyor.status()


def test_a_wrong_device_id_never_answers_as_the_right_one(make_driver, backend):
    conveyor = make_driver(device_id=7)
    err, elapsed = _timed(conveyor.status)
    if backend == "modbus-tcp":  # the TCP side answers like a gateway without that unit
        assert type(err) is DeviceFaultError and "exception 11" in str(err)
    else:  # on an RS-485 line nobody answers
        assert type(err) is DriverTimeoutError
    assert elapsed < WORST_CASE_S


def test_a_reply_with_too_few_registers_is_a_protocol_error(conveyor, monkeypatch):
    """Error path the simulator cannot produce (pymodbus frames lengths correctly): a mock."""
    conveyor.status()  # the link exists
    client = conveyor.transport._client
    monkeypatch.setattr(
        client, "read_input_registers",
        lambda *a, **k: SimpleNamespace(isError=lambda: False, registers=[0, 0]),
    )
    with pytest.raises(ProtocolError, match="asked for 5 values, device sent 2"):
        conveyor.status()


def test_a_device_failure_on_the_edge_counters_is_not_taken_for_a_missing_register(conveyor, plant):
    # Exception 4 (SERVER DEVICE FAILURE) is the drive failing, not a map without counters:
    # no advice to switch the counters off.
    plant.faults.inject("modbus_exception", target="conveyor", code=4)
    err, _ = _timed(lambda: conveyor.wait_photo_eye("entry", timeout_s=0.5))
    plant.faults.clear("modbus_exception")
    assert type(err) is DeviceFaultError and "exception 4" in str(err)
    assert "edge_counts: null" not in str(err)
