"""Link and device faults of the I/O coupler become the DriverError tree within the timeout;
the keep-alive survives a lost link and the driver works again when the coupler is back."""

from __future__ import annotations

import time

import pytest

from drivers.errors import DeviceFaultError, DriverError, DriverTimeoutError, NotConnectedError, ProtocolError

WORST_CASE_S = 0.4 + 0.2  # timeout_s 0.2 × 2 attempts, plus slack


def _timed(call):
    t0 = time.monotonic()
    try:
        call()
    except DriverError as err:
        return err, time.monotonic() - t0
    raise AssertionError("no DriverError raised")


@pytest.mark.parametrize(
    ("kind", "params", "expected", "text"),
    [
        ("modbus_exception", {"code": 4}, DeviceFaultError, "exception 4 (SERVER DEVICE FAILURE)"),
        ("modbus_drop", {}, DriverTimeoutError, "no answer from device 1"),
        ("modbus_delay", {"delay_s": 0.5}, DriverTimeoutError, "no answer from device 1"),
        ("modbus_garbage", {}, ProtocolError, "are not a valid Modbus"),
    ],
)
def test_each_fault_is_its_error_within_the_bound_and_then_clears(make_io, plant, kind, params, expected, text):
    io = make_io(keepalive=False)
    plant.faults.inject(kind, target="io", **params)
    err, elapsed = _timed(lambda: io.set_valves([2], True))
    assert type(err) is expected and text in str(err), err
    assert elapsed < WORST_CASE_S
    plant.faults.clear(kind)
    time.sleep(0.6 - elapsed if kind == "modbus_delay" else 0)
    io.set_valves([2], True)
    assert plant.pneumatics.valve_open[1]
    assert io.read_inputs().estop_healthy


def test_faults_aimed_at_the_conveyor_leave_the_coupler_alone(io, plant):
    plant.faults.inject("modbus_drop", target="conveyor")
    assert io.read_inputs().door_closed


def test_the_keepalive_reports_a_lost_coupler_and_recovers(io, plant, service, backend):
    io.set_valves([1], True)
    service.stop_serving()
    deadline = time.monotonic() + 2.0
    while io.transport.last_keepalive_error is None:
        assert time.monotonic() < deadline, "the keep-alive did not notice the lost coupler"
        time.sleep(0.02)
    assert isinstance(io.transport.last_keepalive_error, NotConnectedError if backend == "modbus-tcp" else DriverTimeoutError)
    assert io.transport.keepalive_failures >= 1
    # Silent long enough, the coupler's own watchdog made the outputs safe.
    time.sleep(0.4)
    assert not plant.pneumatics.valve_open[0]
    service.resume_serving()
    deadline = time.monotonic() + 2.0
    while io.transport.last_keepalive_error is not None:
        assert time.monotonic() < deadline, "the keep-alive did not recover"
        time.sleep(0.02)
    io.set_valves([1], True)
    assert plant.pneumatics.valve_open[0]
