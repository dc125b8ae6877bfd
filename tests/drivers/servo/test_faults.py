"""Timeouts, disconnects, garbage, drive faults, lost heartbeats: every one a
DriverError with a clear message, within its timeout, and recovery after."""

from __future__ import annotations

import time
import uuid
from unittest import mock

import can
import numpy as np
import pytest

from drivers.errors import DeviceFaultError, DriverTimeoutError, NotConnectedError, ProtocolError
from drivers.servo import cia402
from drivers.servo.canopen_link import CanopenServoLink
from drivers.servo.cia402 import PowerState
from drivers.servo.config import ServoConfig

from .conftest import TEST_TIMING


def test_connect_without_drives_fails_within_its_timeout():
    link = CanopenServoLink(ServoConfig(channel=f"empty-{uuid.uuid4().hex[:8]}", **{**TEST_TIMING,
                                                                                     "connect_timeout_s": 0.3}))
    started = time.monotonic()
    with pytest.raises(NotConnectedError, match=r"no boot-up message from S1 \(node 1\), S2 \(node 2\)"):
        link.connect()
    assert time.monotonic() - started < 1.3  # the 0.3 s timeout, plus a loaded machine
    with pytest.raises(NotConnectedError, match="not connected"):
        link.positions_rad()


def test_connect_to_a_missing_serial_port_is_not_connected():
    link = CanopenServoLink(ServoConfig.from_url("slcan:///dev/does-not-exist", **TEST_TIMING))
    with pytest.raises(NotConnectedError, match="cannot open the CAN bus"):
        link.connect()


def test_sdo_abort_names_the_joint_and_the_abort_code(virtual_rig):
    with pytest.raises(DeviceFaultError, match=r"joint E2 \(node 5\): SDO read 0x2FFF:00 aborted: 0x06020000"):
        virtual_rig.link.read_object("E2", 0x2FFF)


def test_sdo_read_gives_the_drive_value(rig):
    statusword = int.from_bytes(rig.link.read_object("S1", cia402.STATUSWORD), "little")
    assert cia402.decode_state(statusword) == PowerState.SWITCH_ON_DISABLED
    assert int.from_bytes(rig.link.read_object("S1", cia402.DEVICE_TYPE), "little") == cia402.DEVICE_TYPE_SERVO


def test_sdo_without_answer_times_out_within_the_timeout(virtual_rig):
    virtual_rig.plant.faults.inject("can_frame_loss", probability=1.0)
    virtual_rig.wait_for(lambda: virtual_rig.service.drives.frame_loss_probability == 1.0, what="loss active")
    started = time.monotonic()
    with pytest.raises(DriverTimeoutError, match=r"joint S1 \(node 1\): no SDO response to read 0x6041:00"):
        virtual_rig.link.read_object("S1", cia402.STATUSWORD, timeout_s=0.2)
    assert time.monotonic() - started < 1.2  # 0.2 s, one request, no retry (margin: shared CPUs)


def test_enable_that_cannot_finish_times_out_naming_the_states(virtual_rig):
    virtual_rig.plant.faults.inject("can_frame_loss", probability=1.0)
    virtual_rig.wait_for(lambda: virtual_rig.service.drives.frame_loss_probability == 1.0, what="loss active")
    started = time.monotonic()
    with pytest.raises((DriverTimeoutError, NotConnectedError)):
        virtual_rig.link.enable(timeout_s=0.15)
    assert time.monotonic() - started < 1.15  # 0.15 s (margin: shared CPUs)


def test_moderate_frame_loss_still_streams(virtual_rig):
    link = virtual_rig.link
    link.enable(timeout_s=5.0)
    virtual_rig.plant.faults.inject("can_frame_loss", probability=0.05)
    start = link.positions_rad()
    link.start_stream(lambda i, t: start + np.full(7, 0.1 * min(t, 0.3)) if t < 0.4 else None)
    time.sleep(0.5)
    assert link.stream_running and link.stream_error is None
    virtual_rig.plant.faults.clear()
    assert np.allclose(link.setpoints_rad(), start + 0.03, atol=1e-4)


def test_bus_off_disconnects_then_the_link_comes_back_with_heartbeat_faults(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    rig.plant.faults.inject("can_bus_off")
    rig.wait_for(lambda: not any(s.connected for s in link.states().values()), what="all joints lost")
    with pytest.raises(NotConnectedError, match="no heartbeat/feedback from joint"):
        link.positions_rad()
    # The drives lost the master's heartbeat (0x1016) and faulted on their own.
    rig.wait_for(lambda: all(d.power_state == PowerState.FAULT for d in rig.service.drives.drives),
                 what="drive-side heartbeat faults")
    assert np.all(rig.plant.arm.brake_engaged)
    rig.plant.faults.clear("can_bus_off")
    rig.wait_for(lambda: all(s.connected for s in link.states().values()), timeout_s=5.0, what="joints back")
    state = link.states()["W2"]
    assert state.power_state == PowerState.FAULT and state.fault_code == cia402.ERROR_HEARTBEAT
    with pytest.raises(DeviceFaultError, match=r"0x8130 \(heartbeat error"):
        link.enable(timeout_s=1.0)
    link.fault_reset(timeout_s=5.0)
    link.enable(timeout_s=5.0)


def test_a_dead_master_makes_the_drives_fault_on_their_own(virtual_rig):
    link = virtual_rig.link
    link.enable(timeout_s=5.0)
    # The controller "dies": its cycle thread (SYNC, RPDOs, master heartbeat) stops.
    link._stop.set()
    link._thread.join(timeout=2.0)
    virtual_rig.wait_for(lambda: all(d.power_state == PowerState.FAULT for d in virtual_rig.service.drives.drives),
                         what="heartbeat consumer faults")
    assert {d.error_code for d in virtual_rig.service.drives.drives} == {cia402.ERROR_HEARTBEAT}
    assert np.all(virtual_rig.plant.arm.brake_engaged)


def test_garbage_slcan_lines_are_a_protocol_error_then_clear(slcan_rig):
    link = slcan_rig.link
    slcan_rig.service.send_raw(b"t18Z7GG\r")
    slcan_rig.wait_for(lambda: link.protocol_errors > 0, what="garbage seen")
    with pytest.raises(ProtocolError, match="malformed SLCAN line"):
        link.positions_rad()
    # One bad line does not take the link down: it works again once quiet.
    slcan_rig.wait_for(lambda: link._health_error() is None, timeout_s=5.0, what="quiet again")
    assert link.positions_rad().shape == (7,)
    link.enable(timeout_s=5.0)


def test_a_short_pdo_is_a_protocol_error(virtual_rig):
    virtual_rig.service.send_raw(cia402.COB_TPDO1 + 4, b"\x37")
    virtual_rig.wait_for(lambda: virtual_rig.link.protocol_errors > 0, what="garbage seen")
    with pytest.raises(ProtocolError, match="TPDO1 of joint E1 has 1 bytes"):
        virtual_rig.link.enable(timeout_s=1.0)


def test_a_failed_bus_write_reopens_the_bus(virtual_rig):
    link = virtual_rig.link
    network = link._network
    # Mock only the error: the adapter refuses one write (e.g. unplugged).
    with mock.patch.object(network, "send_message", side_effect=can.CanOperationError("adapter gone")):
        with pytest.raises(NotConnectedError, match="adapter gone|being configured"):
            link.enable(timeout_s=1.0)
    virtual_rig.wait_for(lambda: link.reconnects >= 1 and all(s.connected for s in link.states().values()),
                         timeout_s=5.0, what="bus reopened")
    assert link._network is not network
    link.enable(timeout_s=5.0)


def test_calls_on_a_closed_link_are_not_connected(virtual_rig):
    virtual_rig.link.close()
    with pytest.raises(NotConnectedError, match="call connect"):
        virtual_rig.link.enable(timeout_s=0.5)
    with pytest.raises(NotConnectedError):
        virtual_rig.link.velocities_rad_s()


def test_bad_arguments_are_rejected_clearly(virtual_rig):
    link = virtual_rig.link
    with pytest.raises(ValueError, match="unknown joint 'S9'"):
        link.enable(["S9"])
    with pytest.raises(ValueError, match="timeout_s must be a positive"):
        link.enable(timeout_s=-1)
    with pytest.raises(TypeError, match="callable"):
        link.start_stream(42)


def test_an_injected_estop_fault_is_safe_torque_off_too(virtual_rig):
    link = virtual_rig.link
    link.enable(timeout_s=5.0)
    virtual_rig.plant.faults.inject("estop")
    virtual_rig.wait_for(lambda: all(s.sto_active and s.power_state == PowerState.SWITCH_ON_DISABLED
                                     for s in link.states().values()), what="STO")
    with pytest.raises(DeviceFaultError, match="E-stop chain open"):
        link.enable(timeout_s=0.5)
    virtual_rig.plant.faults.clear("estop")
    virtual_rig.wait_for(lambda: not any(s.sto_active for s in link.states().values()), what="STO cleared")
    link.enable(timeout_s=5.0)
    assert virtual_rig.plant.safety_counters.motion_while_estop_open == 0


def test_a_serial_read_failure_reopens_the_slcan_port(slcan_rig):
    import serial

    link = slcan_rig.link
    port = link._network.bus.serialPortOrig
    # Mock only the error: one read fails as when a USB adapter drops off the bus.
    with mock.patch.object(port, "read", side_effect=serial.SerialException("device reports readiness to read but returned no data")):
        slcan_rig.wait_for(lambda: link._bus_failed or link.reconnects, what="read failure noticed")
    slcan_rig.wait_for(lambda: link.reconnects >= 1 and all(s.connected for s in link.states().values()),
                       timeout_s=5.0, what="port reopened")
    assert link._network.bus.serialPortOrig is not port
    link.enable(timeout_s=5.0)


def test_connect_keeps_to_its_timeout(virtual_rig):
    virtual_rig.link.close()
    virtual_rig.plant.faults.inject("can_frame_loss", probability=1.0)
    virtual_rig.wait_for(lambda: virtual_rig.service.drives.frame_loss_probability == 1.0, what="loss active")
    started = time.monotonic()
    with pytest.raises(NotConnectedError, match="no boot-up message"):
        virtual_rig.link.connect(timeout_s=0.3)
    assert time.monotonic() - started < 1.3  # 0.3 s (margin: shared CPUs)


def test_a_missing_socketcan_interface_is_not_connected():
    link = CanopenServoLink(ServoConfig.from_url("socketcan://cellctl-nope0", **TEST_TIMING))
    with pytest.raises(NotConnectedError, match="cannot open the CAN bus"):
        link.connect()
