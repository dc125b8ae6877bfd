"""The quick stop is confirmed from the drives' own statusword, never assumed:
lost CAN frames are sent again every cycle until every drive reports a stopped
state, and a stop still unconfirmed at its deadline is StopNotConfirmedError
naming the drives.  Over every transport (the ``rig`` fixture)."""

from __future__ import annotations

import threading
import time
import uuid

import pytest

from drivers.errors import CommandRefusedError, StopNotConfirmedError
from drivers.servo import cia402
from drivers.servo.canopen_link import CanopenServoLink
from drivers.servo.cia402 import PowerState
from drivers.servo.config import ServoConfig

from .conftest import TEST_TIMING

ALL_JOINTS = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")


def _lose_every_frame(rig) -> None:
    rig.plant.faults.inject("can_frame_loss", probability=1.0)
    rig.wait_for(lambda: rig.service.drives.frame_loss_probability == 1.0, what="frame loss active")


def _drive_states(rig) -> set[PowerState]:
    return {drive.power_state for drive in rig.service.drives.drives}


def test_quick_stop_returns_once_every_drive_confirmed_it(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    link.quick_stop(timeout_s=2.0)
    assert link.stop_confirmed() and link.unconfirmed_stops() == []
    # Confirmed from feedback: the link's view and the drives' own state agree.
    assert all(state.power_state in cia402.STOPPED_STATES for state in link.states().values())
    assert _drive_states(rig) <= cia402.STOPPED_STATES


def test_frames_lost_during_the_quick_stop_are_sent_again_until_confirmed(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    _lose_every_frame(rig)
    link.request_quick_stop()
    time.sleep(10 * rig.period_s)
    # Every frame of the request was lost: the drives still run, nothing is confirmed.
    assert _drive_states(rig) == {PowerState.OPERATION_ENABLED}
    assert link.unconfirmed_stops() == list(ALL_JOINTS)
    assert not link.stop_confirmed()
    # The bus comes back well within the heartbeat timeout: the quick stop the
    # cycle thread keeps sending reaches the drives and their statuswords confirm it.
    healer = threading.Timer(0.1, rig.plant.faults.clear, ["can_frame_loss"])
    healer.start()
    try:
        link.quick_stop(timeout_s=3.0)
    finally:
        healer.join()
    assert link.unconfirmed_stops() == []
    assert _drive_states(rig) <= {PowerState.QUICK_STOP_ACTIVE, PowerState.SWITCH_ON_DISABLED}
    assert all(not drive.master_lost for drive in rig.service.drives.drives)  # stopped by the command, not a timeout


def test_a_quick_stop_no_drive_confirms_raises_naming_every_drive(rig):
    link = rig.link
    link.enable(timeout_s=5.0)
    _lose_every_frame(rig)
    started = time.monotonic()
    with pytest.raises(StopNotConfirmedError, match=r"stop not confirmed on S1, S2, S3, E1, E2, W1, W2 within 0.2 s") \
            as caught:
        link.quick_stop(timeout_s=0.2)
    assert time.monotonic() - started < 1.2  # its deadline, not more (margin: shared CPUs)
    assert caught.value.devices == ALL_JOINTS
    assert _drive_states(rig) == {PowerState.OPERATION_ENABLED}  # really not stopped: the error is the truth
    rig.plant.faults.clear()
    link.quick_stop(timeout_s=3.0)  # the request still stands and is confirmed once frames pass
    assert _drive_states(rig) <= cia402.STOPPED_STATES


def test_moderate_frame_loss_still_confirms_the_quick_stop(virtual_rig):
    link = virtual_rig.link
    link.enable(timeout_s=5.0)
    virtual_rig.plant.faults.inject("can_frame_loss", probability=0.5)
    virtual_rig.wait_for(lambda: virtual_rig.service.drives.frame_loss_probability == 0.5, what="frame loss active")
    link.quick_stop(timeout_s=3.0)
    assert _drive_states(virtual_rig) <= cia402.STOPPED_STATES


def test_a_drive_whose_feedback_is_lost_is_named_and_the_others_confirm(virtual_rig):
    link = virtual_rig.link
    link.enable(timeout_s=5.0)
    virtual_rig.plant.faults.inject("heartbeat_lost", node=2)
    virtual_rig.wait_for(lambda: not link.states()["S2"].connected, what="S2 heartbeat lost")
    with pytest.raises(StopNotConfirmedError, match=r"stop not confirmed on S2 within") as caught:
        link.quick_stop(timeout_s=0.3)
    assert caught.value.devices == ("S2",)
    # The others confirmed it; S2 may well have stopped, but without its heartbeat the link cannot vouch for it.
    assert [name for name in ALL_JOINTS if name != "S2"] == [
        name for name, state in link.states().items() if state.connected and state.power_state in cia402.STOPPED_STATES]


def test_a_quick_stop_on_a_closed_link_is_not_confirmed_at_once():
    link = CanopenServoLink(ServoConfig(channel=f"closed-{uuid.uuid4().hex[:8]}", **TEST_TIMING))
    started = time.monotonic()
    with pytest.raises(StopNotConfirmedError, match="stop not confirmed on S1, S2"):
        link.quick_stop(timeout_s=5.0)
    assert time.monotonic() - started < 1.0  # nothing can be sent: no waiting for the deadline
    assert link.unconfirmed_stops() == list(ALL_JOINTS)


def test_confirmation_needs_a_request_and_a_new_enable_withdraws_it(rig):
    link = rig.link
    with pytest.raises(CommandRefusedError, match="no quick stop requested"):
        link.unconfirmed_stops()
    link.enable(timeout_s=5.0)
    link.quick_stop(timeout_s=2.0)
    link.enable(timeout_s=5.0)
    with pytest.raises(CommandRefusedError, match="no quick stop requested"):
        link.stop_confirmed()


def test_a_stream_source_may_request_the_quick_stop_but_not_wait_for_it(virtual_rig):
    link = virtual_rig.link
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    seen: dict[str, Exception] = {}

    def source(i, t):
        if i == 5:
            try:
                link.quick_stop()
            except CommandRefusedError as err:  # the cycle thread cannot wait for its own feedback
                seen["error"] = err
                raise
        return start

    link.start_stream(source)
    assert link.wait_stream(timeout_s=5.0)  # the request ended the stream before quick_stop() raised
    virtual_rig.wait_for(lambda: "error" in seen, what="quick_stop() to refuse waiting on the cycle thread")
    assert "request_quick_stop" in str(seen["error"])
    link.quick_stop(timeout_s=2.0)  # the stop it requested stands and is confirmed
