"""Interlock logic: E-stop, door, reset edge and air-pressure hysteresis."""

from __future__ import annotations

import itertools
import threading
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cellctl.errors import ConfigError, SupervisorError
from cellctl.supervisor.interlocks import (
    FAIL_SAFE,
    InterlockConfig,
    InterlockLogic,
    InterlockLoop,
    IoSnapshot,
)
from cellctl.supervisor.packml import Command, PackMLMachine, State, run_acting_state

S, C = State, Command
OK = IoSnapshot(estop_chain_closed=True, door_closed=True, air_pressure_ok=True, reset_pressed=False)
ESTOP = OK._replace(estop_chain_closed=False)
DOOR = OK._replace(door_closed=False)
PRESS = OK._replace(reset_pressed=True)


class Inputs:
    """Settable inputs, read by the loop like a DigitalIO would be."""

    def __init__(self, snapshot: IoSnapshot = OK) -> None:
        self.snapshot = snapshot
        self.fail = False

    def __call__(self) -> IoSnapshot:
        if self.fail:
            raise OSError("Modbus timeout on the IO coupler")
        return self.snapshot


def cell(state: State, inputs: Inputs | None = None, stable_s: float = 0.5):
    machine = PackMLMachine(initial=state)
    inputs = inputs or Inputs()
    now = [0.0]
    loop = InterlockLoop(machine, InterlockLogic(InterlockConfig(pressure_stable_s=stable_s)), inputs,
                         clock=lambda: now[0])
    return machine, inputs, loop, now


@pytest.mark.parametrize("trip", [ESTOP, DOOR], ids=["estop", "door"])
@pytest.mark.parametrize("state", list(State), ids=lambda s: s.title)
def test_estop_or_door_in_every_state_aborts(state, trip):
    machine, inputs, loop, _ = cell(state)
    outputs = []
    loop._apply = outputs.append
    loop.tick()  # healthy first
    inputs.snapshot = trip
    result = loop.tick()
    assert result.outputs.quick_stop_drives and result.outputs.stop_conveyor
    assert result.outputs.keep_vacuum_valves  # a held item is not dropped
    assert result.safe_stop_begins
    assert outputs[-1] is result
    if state is S.ABORTED:
        assert machine.state is S.ABORTED and result.commands == ()
    else:
        assert machine.state is S.ABORTING
        assert run_acting_state(machine, {}) and machine.state is S.ABORTED
    # Still open on the next tick: still a safe stop, but not a new one, and no repeat Abort.
    again = loop.tick()
    assert again.outputs.safe_stop and not again.safe_stop_begins and again.commands == ()
    loop.close()


def test_reset_needs_healthy_inputs_and_a_rising_edge():
    machine, inputs, loop, _ = cell(S.EXECUTE)
    loop.tick()
    inputs.snapshot = ESTOP
    loop.tick()
    run_acting_state(machine, {})
    assert machine.state is S.ABORTED
    # Pressing while the chain is open: refused, and software Clear too.
    inputs.snapshot = ESTOP._replace(reset_pressed=True)
    assert "reset_refused" in loop.tick().events
    assert machine.state is S.ABORTED
    with pytest.raises(SupervisorError, match="Clear refused in state Aborted: E-stop chain open"):
        machine.command("clear")
    # Chain closes while the button is still held: no edge, no Clear.
    inputs.snapshot = PRESS
    assert loop.tick().commands == ()
    assert machine.state is S.ABORTED
    with pytest.raises(SupervisorError, match="not acknowledged; press the reset button"):
        machine.command("clear")
    # Release, press: the edge clears.
    inputs.snapshot = OK
    loop.tick()
    inputs.snapshot = PRESS
    assert loop.tick().commands == (C.CLEAR,)
    assert machine.state is S.CLEARING
    run_acting_state(machine, {})
    # A second edge in Stopped resets.
    inputs.snapshot = OK
    loop.tick()
    inputs.snapshot = PRESS
    assert loop.tick().commands == (C.RESET,)
    assert machine.state is S.RESETTING
    loop.close()


def test_a_button_pressed_at_start_up_is_not_an_edge():
    logic = InterlockLogic()
    assert logic.update(PRESS, S.ABORTED, 0.0).commands == ()
    assert logic.update(PRESS, S.ABORTED, 0.005).commands == ()
    assert logic.update(OK, S.ABORTED, 0.010).commands == ()
    assert logic.update(PRESS, S.ABORTED, 0.015).commands == (C.CLEAR,)


def test_low_pressure_suspends_and_resumes_after_hysteresis():
    machine, inputs, loop, now = cell(S.EXECUTE, stable_s=0.5)
    loop.tick()
    inputs.snapshot = OK._replace(air_pressure_ok=False)
    now[0] = 1.0
    result = loop.tick()
    assert result.commands == (C.SUSPEND,) and not result.outputs.safe_stop
    assert machine.state is S.SUSPENDING
    run_acting_state(machine, {})
    assert machine.state is S.SUSPENDED
    # Pressure back, then a dip before the stable time: the timer restarts.
    inputs.snapshot = OK
    now[0] = 1.1
    loop.tick()
    now[0] = 1.5
    assert loop.tick().commands == ()
    with pytest.raises(SupervisorError, match="air pressure not yet stable for 0.5 s"):
        machine.command("unsuspend")
    inputs.snapshot = OK._replace(air_pressure_ok=False)
    now[0] = 1.55
    loop.tick()
    with pytest.raises(SupervisorError, match="Unsuspend refused in state Suspended: air pressure low"):
        machine.command("unsuspend")
    inputs.snapshot = OK
    now[0] = 1.6
    loop.tick()
    now[0] = 2.05  # 0.45 s since the dip ended
    assert loop.tick().commands == ()
    assert machine.state is S.SUSPENDED
    now[0] = 2.1  # 0.5 s
    assert loop.tick().commands == (C.UNSUSPEND,)
    assert machine.state is S.UNSUSPENDING
    run_acting_state(machine, {})
    assert machine.state is S.EXECUTE
    loop.close()


def test_an_operator_stop_during_a_pressure_suspension_is_not_undone():
    machine, inputs, loop, now = cell(S.EXECUTE, stable_s=0.0)
    inputs.snapshot = OK._replace(air_pressure_ok=False)
    loop.tick()
    run_acting_state(machine, {})
    machine.command("stop")
    run_acting_state(machine, {})
    inputs.snapshot = OK
    now[0] = 5.0
    assert loop.tick().commands == ()
    assert machine.state is S.STOPPED and not loop.logic.suspended_by_pressure
    loop.close()


def test_start_refused_while_pressure_low():
    machine, inputs, loop, _ = cell(S.IDLE)
    inputs.snapshot = OK._replace(air_pressure_ok=False)
    loop.tick()
    with pytest.raises(SupervisorError, match="Start refused in state Idle: air pressure low"):
        machine.command("start")
    loop.close()
    assert machine.command("start") is S.STARTING  # the guard left with the loop


def test_inputs_never_read_refuse_reset():
    machine, _, loop, _ = cell(S.STOPPED)
    with pytest.raises(SupervisorError, match="have not been read yet"):
        machine.command("reset")
    loop.close()


def test_unreadable_inputs_fail_safe():
    machine, inputs, loop, _ = cell(S.EXECUTE)
    inputs.fail = True
    result = loop.tick()
    assert result.outputs.safe_stop and machine.state is S.ABORTING
    assert loop.stats.read_failures == 1 and "Modbus timeout" in loop.stats.last_error
    # The abort says the inputs were unreadable, not that someone pressed an E-stop.
    assert result.reason.startswith("safety inputs unreadable, treated as an open E-stop chain")
    assert "Modbus timeout" in result.reason
    loop.close()


# Exhaustive: every pair of successive snapshots in every state.
_ALL = [IoSnapshot(*bits) for bits in itertools.product([False, True], repeat=4)]


@pytest.mark.parametrize("state", list(State), ids=lambda s: s.title)
def test_every_pair_of_snapshots_in_every_state(state):
    for before, now in itertools.product(_ALL, _ALL):
        logic = InterlockLogic(InterlockConfig(pressure_stable_s=0.0))
        logic.update(before, state, 0.0)
        result = logic.update(now, state, 1.0)
        healthy = now.estop_chain_closed and now.door_closed
        edge = now.reset_pressed and not before.reset_pressed
        assert result.outputs.safe_stop is (not healthy)
        assert result.outputs.keep_vacuum_valves is (not healthy)
        assert (C.ABORT in result.commands) is (not healthy and state not in (S.ABORTING, S.ABORTED))
        assert (C.CLEAR in result.commands) is (healthy and edge and state is S.ABORTED)
        assert (C.RESET in result.commands) is (healthy and edge and state in (S.STOPPED, S.COMPLETE))
        assert (C.SUSPEND in result.commands) is (healthy and not now.air_pressure_ok and state is S.EXECUTE)
        assert C.UNSUSPEND not in result.commands  # never without a suspension of our own
        assert len(result.commands) <= 2


@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(_ALL), st.floats(0.001, 0.3)), min_size=1, max_size=60))
def test_random_input_sequences_keep_the_invariants(steps):
    machine = PackMLMachine(initial=S.EXECUTE)
    now = [0.0]
    inputs = Inputs()
    loop = InterlockLoop(machine, InterlockLogic(InterlockConfig(pressure_stable_s=0.2)), inputs,
                         clock=lambda: now[0])
    ok_since = None
    try:
        for snapshot, dt in steps:
            now[0] += dt
            if not snapshot.air_pressure_ok:
                ok_since = None
            elif ok_since is None:
                ok_since = now[0]
            state_before = machine.state
            inputs.snapshot = snapshot
            result = loop.tick()
            if not (snapshot.estop_chain_closed and snapshot.door_closed):
                assert machine.state in (S.ABORTING, S.ABORTED)
            if C.UNSUSPEND in result.commands:
                assert state_before is S.SUSPENDED and now[0] - ok_since >= 0.2
            # The cycle worker completes acting states (Execute excepted).
            run_acting_state(machine, {})
            if machine.state is S.STOPPED:
                machine.command("reset")
            elif machine.state is S.IDLE and loop.logic.guard(S.IDLE, C.START) is None:
                machine.command("start")
    finally:
        loop.close()


def test_the_thread_aborts_within_a_few_periods():
    machine = PackMLMachine(initial=S.EXECUTE)
    inputs = Inputs()
    applied = []
    loop = InterlockLoop(machine, InterlockLogic(InterlockConfig(period_s=0.005)), inputs,
                         lambda r: applied.append(r) if r.safe_stop_begins else None)
    with loop:
        time.sleep(0.05)
        tripped_at = time.monotonic()
        inputs.snapshot = ESTOP
        machine.wait_for([S.ABORTING], timeout_s=2.0)
        reaction_s = time.monotonic() - tripped_at
        assert applied and applied[0].outputs.quick_stop_drives
    assert loop.stats.ticks >= 5
    assert reaction_s < 1.0  # generous: the 2-core CI box is shared
    assert not any(t.name == "cellctl-interlocks" for t in threading.enumerate())
    with pytest.raises(SupervisorError, match="not started|already"):
        loop.start().start()
    loop.close()


def test_config_is_checked():
    with pytest.raises(ConfigError, match="interlocks.period_s: must be in"):
        InterlockConfig(period_s=0)
    with pytest.raises(ConfigError, match="pressure_stable_s"):
        InterlockConfig(pressure_stable_s=-1)
    assert FAIL_SAFE.estop_chain_closed is False


def test_the_safe_stop_is_retried_until_confirmed_and_escalated_when_the_drives_do_not_confirm():
    """Pure error path (the drives' real failures are in tests/cellctl/cell/test_stops.py)."""
    from cellctl.supervisor.interlocks import SafeStop

    done = []
    drives_fail = [True]
    clock = [0.0]

    def quick_stop():
        done.append("quick_stop")
        if drives_fail[0]:
            raise OSError("CAN bus-off")

    safe_stop = SafeStop(quick_stop, lambda: done.append("conveyor_stop"),
                         request_sto=lambda: done.append("sto_request"), retry_s=0.1, clock=lambda: clock[0])
    machine, inputs, loop, _ = cell(S.EXECUTE)
    loop._apply = safe_stop
    loop.tick()
    inputs.snapshot = ESTOP
    loop.tick()
    # Both parts at once (the belt despite the drive error), then the next layer: the STO request.
    assert done == ["quick_stop", "conveyor_stop", "sto_request"]
    assert "safe stop not confirmed: drives: OSError: CAN bus-off" in loop.stats.last_error
    assert machine.state is S.ABORTING  # the command went out even though an output failed
    assert list(safe_stop.unconfirmed) == ["drives"]
    loop.tick()  # within retry_s: nothing again
    assert done == ["quick_stop", "conveyor_stop", "sto_request"]
    clock[0] = 0.15
    loop.tick()  # retried: only what is not confirmed; STO was requested already
    assert done[3:] == ["quick_stop"] and list(safe_stop.unconfirmed) == ["drives"]
    drives_fail[0] = False
    clock[0] = 0.3
    loop.tick()
    assert done[4:] == ["quick_stop"] and safe_stop.unconfirmed == {}
    assert safe_stop.confirmed_after_s == pytest.approx(0.3)
    clock[0] = 0.5
    loop.tick()  # confirmed: a still open chain asks for nothing more
    assert len(done) == 5
    loop.close()


def test_a_confirmed_safe_stop_acts_once_and_a_closed_chain_ends_the_retries():
    from cellctl.supervisor.interlocks import SafeStop

    done = []
    clock = [0.0]

    def belt_refuses():
        done.append("conveyor_stop")
        raise OSError("exception code 4")

    safe_stop = SafeStop(lambda: done.append("quick_stop"), belt_refuses, retry_s=0.1, clock=lambda: clock[0])
    machine, inputs, loop, _ = cell(S.EXECUTE)
    loop._apply = safe_stop
    inputs.snapshot = ESTOP
    loop.tick()
    assert done == ["quick_stop", "conveyor_stop"] and list(safe_stop.unconfirmed) == ["belt"]
    inputs.snapshot = OK
    clock[0] = 0.2
    loop.tick()  # the chain closed: the Aborting action confirms the rest, not the interlocks
    assert done == ["quick_stop", "conveyor_stop"] and safe_stop.unconfirmed == {}
    loop.close()


def test_an_open_door_is_logged_once_not_every_tick_and_its_closing_once(monkeypatch):
    from cellctl.supervisor import interlocks

    logs = []

    class Recorder:
        def __getattr__(self, level):
            return lambda event, **fields: logs.append({"event": event, "level": level, **fields})

    monkeypatch.setattr(interlocks, "log", Recorder())
    machine, inputs, loop, _ = cell(S.EXECUTE)
    loop.tick()
    inputs.snapshot = DOOR
    for _ in range(50):
        loop.tick()
    inputs.snapshot = OK
    loop.tick()
    loop.tick()
    interlock = [e for e in logs if e["event"] == "interlock"]
    assert len(interlock) == 1
    assert interlock[0]["events"] == ["door_open"] and interlock[0]["commands"] == ["Abort"]
    assert [e["was"] for e in logs if e["event"] == "interlock_clear"] == [["door_open"]]
    loop.close()
