"""The ServoLink contract, run over every backend (virtual bus, SLCAN on a pty,
the streamer process) and, on the virtual bus, with every joint in IP mode."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

from drivers.errors import DeviceFaultError, MotionAbortedError, NotConnectedError, SetpointRangeError, CommandRefusedError
from drivers.servo import cia402
from drivers.servo.cia402 import PowerState

from .conftest import ramp_source


def _true_positions(rig):
    with rig.plant.lock:
        return rig.plant.arm.positions_rad()


def test_connect_reports_seven_disabled_joints_with_brakes(rig):
    states = rig.link.states()
    assert list(states) == ["S1", "S2", "S3", "E1", "E2", "W1", "W2"]
    assert [s.node for s in states.values()] == [1, 2, 3, 4, 5, 6, 7]
    assert all(s.power_state == PowerState.SWITCH_ON_DISABLED for s in states.values())
    assert all(s.brake_engaged and s.connected and s.mode == rig.mode(name) for name, s in states.items())
    assert np.allclose(rig.link.positions_rad(), _true_positions(rig), atol=1e-4)


def test_enable_releases_brakes_and_disable_engages_them(rig):
    rig.link.enable(timeout_s=5.0)
    states = rig.link.states()
    assert all(s.power_state == PowerState.OPERATION_ENABLED for s in states.values())
    rig.wait_for(lambda: not any(s.brake_engaged for s in rig.link.states().values()), what="brakes released")
    rig.link.disable(["E1"], timeout_s=5.0)
    states = rig.link.states()
    assert states["E1"].power_state == PowerState.SWITCH_ON_DISABLED
    assert states["S1"].power_state == PowerState.OPERATION_ENABLED
    rig.wait_for(lambda: rig.link.states()["E1"].brake_engaged, what="E1 brake")


def test_stream_moves_the_arm_along_the_setpoints(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    seen = []
    velocity = np.array([0.2, -0.2, 0.3, -0.3, 0.5, 0.5, -0.5])  # rad/s, within every joint's limit

    link.start_stream(ramp_source(start, velocity, 0.5, seen))
    assert link.wait_stream(timeout_s=5.0)
    assert link.stream_error is None
    assert [i for i, _ in seen] == list(range(len(seen)))  # once per cycle, in order
    times = np.array([t for _, t in seen])
    assert np.all(np.diff(times) > 0)
    # about one call per period (generous: 2 shared cores)
    assert len(seen) >= 0.2 * 0.5 / rig.period_s
    last = link.setpoints_rad()
    rig.wait_for(lambda: np.allclose(_true_positions(rig), last, atol=1e-4), what="arm settled at the last setpoint")
    moved = _true_positions(rig) - start
    assert np.all(np.sign(moved) == np.sign(velocity))
    rig.wait_for(lambda: np.allclose(link.positions_rad(), _true_positions(rig), atol=1e-4), what="feedback")


def test_none_holds_the_last_setpoint(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    step = np.array([0.001, 0, 0, 0, 0, 0, 0])  # 0.25 rad/s at 4 ms
    calls = []

    def source(cycle_index, t_s):
        calls.append(cycle_index)
        return start + step * (cycle_index + 1) if cycle_index < 10 else None

    link.start_stream(source)
    rig.wait_for(lambda: len(calls) > 30, what="30 cycles")
    target = start + step * 10
    if getattr(link, "lookahead", False):  # the source runs ahead of the cycle: let the stream catch up
        rig.wait_for(lambda: np.allclose(link.setpoints_rad(), target, atol=1e-5), what="the 10th setpoint played")
    assert np.allclose(link.setpoints_rad(), target, atol=1e-5)
    rig.wait_for(lambda: abs(_true_positions(rig)[0] - target[0]) < 1e-4, what="S1 at target")
    assert link.stream_running and link.stream_error is None
    link.stop_stream()
    assert not link.stream_running


def test_setpoint_outside_the_joint_range_stops_the_stream(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    beyond = start.copy()
    beyond[1] = math.radians(120)  # S2 range is ±91°
    link.start_stream(lambda i, t: beyond)
    assert link.wait_stream(timeout_s=5.0)
    assert isinstance(link.stream_error, SetpointRangeError)
    assert "S2" in str(link.stream_error)
    assert np.allclose(link.setpoints_rad(), start, atol=1e-4)  # held, nothing sent


def test_setpoint_jump_faster_than_the_joint_stops_the_stream(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    jump = link.positions_rad() + np.array([0, 0, 0, 0.3, 0, 0, 0])
    link.start_stream(lambda i, t: jump)
    assert link.wait_stream(timeout_s=5.0)
    assert isinstance(link.stream_error, MotionAbortedError)
    assert "E1" in str(link.stream_error) and "max_velocity_rad_s" in str(link.stream_error)


def test_stream_needs_every_joint_enabled(rig):
    rig.link.enable(["S1"], timeout_s=5.0)
    with pytest.raises(CommandRefusedError, match="S2"):
        rig.link.start_stream(lambda i, t: None)


def test_quick_stop_reaches_the_drives_before_the_next_sync(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    link.start_stream(lambda i, t: start + 0.3 * min(t, 1.0))
    time.sleep(0.2)
    link.request_quick_stop()
    sent_when_it_returned = link.cycles  # SYNCs the link had sent (only it sends SYNC here)
    drive = rig.drive("W2")
    rig.wait_for(lambda: drive.power_state != PowerState.OPERATION_ENABLED, timeout_s=5.0, what="W2 quick stop")
    syncs_at_quick_stop = next(syncs for syncs, state, _ in drive.transitions if state == PowerState.QUICK_STOP_ACTIVE)
    # The RPDOs went out at once, ahead of every SYNC sent after the call: the
    # drive quick-stopped before a SYNC of the next cycle reached it.
    assert syncs_at_quick_stop <= sent_when_it_returned
    assert not link.stream_running
    link.quick_stop()  # the standing request, now confirmed by every drive
    assert link.unconfirmed_stops() == []
    rig.wait_for(lambda: all(s.power_state == PowerState.SWITCH_ON_DISABLED for s in link.states().values()),
                 what="all drives stopped then disabled (0x605A = 2)")
    assert np.all(np.abs(rig.plant.arm.velocity_rad_s) < 1e-3)
    link.enable(timeout_s=5.0)  # and back


def test_drive_fault_names_the_joint_and_its_error_code(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    link.start_stream(lambda i, t: start)
    rig.plant.faults.inject("drive_fault", node=2, code=0x2310)
    assert link.wait_stream(timeout_s=5.0)
    assert isinstance(link.stream_error, DeviceFaultError)
    assert "S2" in str(link.stream_error) and "0x2310" in str(link.stream_error)
    state = link.states()["S2"]
    assert state.power_state == PowerState.FAULT and state.fault_code == 0x2310 and state.brake_engaged
    with pytest.raises(DeviceFaultError, match=r"S2 \(node 2\) in fault: 0x603F = 0x2310"):
        link.enable(timeout_s=1.0)
    rig.plant.faults.clear("drive_fault")
    link.fault_reset(["S2"], timeout_s=5.0)
    assert link.states()["S2"].fault_code == 0
    link.enable(timeout_s=5.0)
    assert link.states()["S2"].power_state == PowerState.OPERATION_ENABLED


def test_lost_drive_heartbeat_is_not_connected_for_that_joint_then_recovers(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    link.start_stream(lambda i, t: start)
    rig.plant.faults.inject("heartbeat_lost", node=3)
    rig.wait_for(lambda: not link.states()["S3"].connected, timeout_s=5.0, what="S3 heartbeat loss")
    assert link.states()["S1"].connected
    with pytest.raises(NotConnectedError, match="S3"):
        link.positions_rad()
    assert isinstance(link.stream_error, NotConnectedError)
    rig.plant.faults.clear("heartbeat_lost")
    rig.wait_for(lambda: link.states()["S3"].connected, timeout_s=5.0, what="S3 heartbeat back")
    assert link.positions_rad().shape == (7,)


def test_estop_quick_stops_the_drives_and_refuses_enable_until_healthy(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    link.start_stream(lambda i, t: start + np.full(7, 0.1 * min(t, 1.0)))
    time.sleep(0.1)
    with rig.plant.lock:
        rig.plant.safety.estop_healthy = False
    assert link.wait_stream(timeout_s=5.0)
    rig.wait_for(lambda: all(s.sto_active and s.power_state == PowerState.SWITCH_ON_DISABLED
                             for s in link.states().values()), what="STO on every joint")
    with pytest.raises(DeviceFaultError, match="safe torque off"):
        link.enable(timeout_s=0.5)
    time.sleep(0.1)
    assert rig.plant.safety_counters.motion_while_estop_open == 0
    with rig.plant.lock:
        rig.plant.safety.estop_healthy = True
    rig.wait_for(lambda: not any(s.sto_active for s in link.states().values()), what="STO cleared")
    link.enable(timeout_s=5.0)


@pytest.mark.arm(initial_rad=[0.1, 0, 0, 0, 0, 0, 0], power_up_encoder_zero_rad=[0.04, 0, 0, 0, 0, 0, 0])
def test_homing_on_the_switch_makes_the_position_valid(rig):
    link = rig.link
    assert not link.states()["S1"].homed
    assert link.positions_rad()[0] == pytest.approx(0.06, abs=1e-4)  # encoder off by its power-up zero
    link.enable(timeout_s=5.0)
    link.home("S1", method=cia402.HOMING_ON_SWITCH, speed_rad_s=0.5, timeout_s=10.0)
    state = link.states()["S1"]
    assert state.homed and state.mode == rig.mode("S1") and state.power_state == PowerState.OPERATION_ENABLED
    rig.wait_for(lambda: abs(link.positions_rad()[0] - _true_positions(rig)[0]) < 2e-3, what="S1 reads true angle")
    assert abs(_true_positions(rig)[0]) < 0.02  # it went to the switch at 0


@pytest.mark.arm(initial_rad=[0.3, 0, 0, 0, 0, 0, 0], power_up_encoder_zero_rad=[0.04, 0, 0, 0, 0, 0, 0])
def test_a_quick_stop_during_homing_fails_the_homing_at_once_not_at_its_timeout(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    outcome = {}

    def home():
        try:  # 0.3 rad at 0.05 rad/s: six seconds of search, stopped long before
            link.home("S1", method=cia402.HOMING_ON_SWITCH, speed_rad_s=0.05, timeout_s=20.0)
        except Exception as err:  # noqa: BLE001 - the test inspects it
            outcome["error"] = err

    worker = threading.Thread(target=home)
    worker.start()
    try:
        rig.wait_for(lambda: link.states()["S1"].mode == cia402.MODE_HOMING, what="S1 homing")
        link.quick_stop()
    finally:
        worker.join(timeout=25.0)
    assert not worker.is_alive()
    error = outcome.get("error")
    assert isinstance(error, DeviceFaultError), error
    # "homing mode" or "homing attained": the quick stop may beat the thread's first wake-up.
    assert "S1 left operation enabled while waiting for homing" in str(error)
    assert not link.states()["S1"].homed


def test_homing_on_current_position_sets_the_home_offset(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    link.home("W1", method=cia402.HOMING_ON_CURRENT_POSITION, offset_rad=0.25, timeout_s=10.0)
    assert link.states()["W1"].homed
    rig.wait_for(lambda: abs(link.positions_rad()[5] - 0.25) < 1e-4, what="W1 reads the home offset")
    with pytest.raises(CommandRefusedError, match="enable"):
        link.disable(["E2"], timeout_s=5.0)
        link.home("E2")


def test_power_loss_forgets_homing_and_the_link_reconfigures_the_drives(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    link.home("S1", method=cia402.HOMING_ON_CURRENT_POSITION, timeout_s=10.0)
    assert link.states()["S1"].homed
    with rig.plant.lock:
        rig.plant.arm.set_power(False)
    rig.wait_for(lambda: not any(s.connected for s in link.states().values()), what="drives silent")
    with pytest.raises(NotConnectedError):
        link.positions_rad()
    with rig.plant.lock:
        rig.plant.arm.set_power(True)
    rig.wait_for(lambda: all(s.connected for s in link.states().values()), timeout_s=5.0, what="drives back")
    states = link.states()
    assert not states["S1"].homed
    assert all(s.power_state == PowerState.SWITCH_ON_DISABLED for s in states.values())
    link.enable(timeout_s=5.0)
