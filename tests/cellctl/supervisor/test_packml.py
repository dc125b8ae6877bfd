"""The PackML machine against the ISA-TR88.00.02-2015 state model."""

from __future__ import annotations

import threading

import pytest

from cellctl.errors import SupervisorError
from cellctl.supervisor.packml import (
    STATE_COMPLETE,
    Command,
    PackMLMachine,
    State,
    UnitMode,
    run_acting_state,
)

S, C = State, Command

# The standard's figure, written out per state (not derived from the code's
# table): state -> {command: next state}.  Every pair not listed is refused.
_STOP = {C.STOP: S.STOPPING}
_ABORT = {C.ABORT: S.ABORTING}
_HOLD = {C.HOLD: S.HOLDING}
EXPECTED: dict[State, dict[Command, State]] = {
    S.STOPPED: {C.RESET: S.RESETTING, **_ABORT},
    S.RESETTING: {**_STOP, **_ABORT},
    S.IDLE: {C.START: S.STARTING, **_STOP, **_ABORT},
    S.STARTING: {**_HOLD, **_STOP, **_ABORT},
    S.EXECUTE: {C.COMPLETE: S.COMPLETING, C.SUSPEND: S.SUSPENDING, **_HOLD, **_STOP, **_ABORT},
    S.COMPLETING: {**_STOP, **_ABORT},
    S.COMPLETE: {C.RESET: S.RESETTING, **_STOP, **_ABORT},
    S.HOLDING: {**_STOP, **_ABORT},
    S.HELD: {C.UNHOLD: S.UNHOLDING, **_STOP, **_ABORT},
    S.UNHOLDING: {**_HOLD, **_STOP, **_ABORT},
    S.SUSPENDING: {**_HOLD, **_STOP, **_ABORT},
    S.SUSPENDED: {C.UNSUSPEND: S.UNSUSPENDING, **_HOLD, **_STOP, **_ABORT},
    S.UNSUSPENDING: {**_HOLD, **_STOP, **_ABORT},
    S.STOPPING: {**_ABORT},
    S.ABORTING: {},
    S.ABORTED: {C.CLEAR: S.CLEARING},
    S.CLEARING: {**_ABORT},
}

EXPECTED_SC = {
    S.STARTING: S.EXECUTE, S.EXECUTE: S.COMPLETING, S.COMPLETING: S.COMPLETE,
    S.RESETTING: S.IDLE, S.HOLDING: S.HELD, S.UNHOLDING: S.EXECUTE,
    S.SUSPENDING: S.SUSPENDED, S.UNSUSPENDING: S.EXECUTE, S.STOPPING: S.STOPPED,
    S.ABORTING: S.ABORTED, S.CLEARING: S.STOPPED,
}


def test_state_and_command_numbers_are_the_packtags():
    assert [(s.value, s.title) for s in State][:4] == [(1, "Clearing"), (2, "Stopped"), (3, "Starting"), (4, "Idle")]
    assert (S.SUSPENDED, S.EXECUTE, S.ABORTED, S.HELD, S.RESETTING, S.COMPLETE) == (5, 6, 9, 11, 15, 17)
    assert len(State) == 17 and len(Command) == 10
    assert (C.RESET, C.START, C.ABORT, C.CLEAR, C.COMPLETE) == (1, 2, 8, 9, 10)
    assert (UnitMode.PRODUCTION, UnitMode.MAINTENANCE, UnitMode.MANUAL) == (1, 2, 3)


def test_expected_table_covers_every_state():
    assert set(EXPECTED) == set(State)


@pytest.mark.parametrize("command", list(Command), ids=lambda c: c.title)
@pytest.mark.parametrize("state", list(State), ids=lambda s: s.title)
def test_every_command_in_every_state(state, command):
    machine = PackMLMachine(initial=state)
    seen = []
    machine.add_listener(seen.append)
    expected = EXPECTED[state].get(command)
    if expected is not None:
        assert machine.command(command, source="test") is expected
        assert machine.state is expected
        assert len(seen) == 1
        assert (seen[0].from_state, seen[0].to_state, seen[0].command) == (state, expected, command)
    else:
        with pytest.raises(SupervisorError) as info:
            machine.command(command)
        message = str(info.value)
        assert f"{command.title} refused in state {state.title}" in message
        for valid in EXPECTED[state]:
            assert valid.title in message.split("valid commands there:")[1]
        assert machine.state is state and seen == []


@pytest.mark.parametrize("state", list(State), ids=lambda s: s.title)
def test_state_complete_in_every_state(state):
    machine = PackMLMachine(initial=state)
    if state in EXPECTED_SC:
        assert state.is_acting
        assert machine.state_complete(state) is EXPECTED_SC[state]
    else:
        assert not state.is_acting
        with pytest.raises(SupervisorError, match="wait state"):
            machine.state_complete(state)
        assert machine.state is state
    assert set(STATE_COMPLETE) == set(EXPECTED_SC)


def test_late_state_complete_after_abort_is_refused():
    machine = PackMLMachine(initial=S.STARTING)
    machine.command("abort")
    with pytest.raises(SupervisorError, match="state complete of Starting refused: the machine is in Aborting"):
        machine.state_complete(S.STARTING)
    assert machine.state is S.ABORTING


def test_a_full_production_run_and_its_transition_log():
    machine = PackMLMachine()
    log = []
    machine.add_listener(log.append)
    machine.command("Reset"); machine.state_complete(S.RESETTING)
    machine.command(C.START); machine.state_complete(S.STARTING)
    machine.command("hold"); machine.state_complete(S.HOLDING)
    machine.command("unhold"); machine.state_complete(S.UNHOLDING)
    machine.command("complete"); machine.state_complete(S.COMPLETING)
    assert machine.state is S.COMPLETE
    path = [t.to_state for t in log]
    assert path == [S.RESETTING, S.IDLE, S.STARTING, S.EXECUTE, S.HOLDING, S.HELD,
                    S.UNHOLDING, S.EXECUTE, S.COMPLETING, S.COMPLETE]
    assert [t.sequence for t in log] == list(range(1, 11))
    assert [t.kind for t in log[:2]] == ["command", "state_complete"]


def test_unknown_command_is_refused_with_the_list():
    with pytest.raises(SupervisorError, match="unknown command 'jump'; commands are Reset, Start"):
        PackMLMachine().command("jump")


@pytest.mark.parametrize("state", list(State), ids=lambda s: s.title)
def test_mode_change_only_in_stopped_idle_aborted(state):
    machine = PackMLMachine(initial=state)
    seen = []
    machine.add_listener(seen.append)
    if state in (S.STOPPED, S.IDLE, S.ABORTED):
        assert machine.set_mode("maintenance") is UnitMode.MAINTENANCE
        assert machine.mode is UnitMode.MAINTENANCE
        assert seen[0].kind == "mode" and seen[0].from_mode is UnitMode.PRODUCTION
    else:
        with pytest.raises(SupervisorError, match=f"refused in state {state.title}; allowed only in Stopped, Idle, Aborted"):
            machine.set_mode(UnitMode.MANUAL)
        assert machine.mode is UnitMode.PRODUCTION and seen == []


def test_jogging_needs_a_non_production_mode_and_a_rest_state():
    machine = PackMLMachine()
    with pytest.raises(SupervisorError, match="jogging refused in unit mode Production"):
        machine.require_manual_motion("jogging")
    machine.set_mode("manual")
    machine.require_manual_motion("homing")  # Stopped + Manual: allowed
    machine.command("reset"); machine.state_complete(S.RESETTING)
    machine.command("start")
    with pytest.raises(SupervisorError, match="homing refused in state Starting"):
        machine.require_manual_motion("homing")


def test_guard_vetoes_but_never_stop_or_abort():
    machine = PackMLMachine(initial=S.IDLE)
    machine.add_guard(lambda state, cmd: "air pressure low" if cmd is C.START else None)
    with pytest.raises(SupervisorError, match="Start refused in state Idle: air pressure low"):
        machine.command("start")
    machine.add_guard(lambda state, cmd: "always")
    assert machine.command("stop") is S.STOPPING


def test_a_failing_listener_does_not_stop_the_others():
    machine = PackMLMachine()
    seen = []

    def broken(_transition):
        raise RuntimeError("listener bug")

    machine.add_listener(broken)
    remove = machine.add_listener(seen.append)
    machine.command("reset")
    assert [t.to_state for t in seen] == [S.RESETTING]
    remove()
    machine.state_complete(S.RESETTING)
    assert len(seen) == 1


def test_run_acting_state_runs_the_action_then_completes():
    machine = PackMLMachine()
    ran = []
    actions = {S.RESETTING: lambda: ran.append("reset"), S.STARTING: lambda: ran.append("start")}
    machine.command("reset")
    assert run_acting_state(machine, actions) is True
    assert machine.state is S.IDLE and ran == ["reset"]
    assert run_acting_state(machine, actions) is False  # Idle is a wait state


def test_run_acting_state_aborts_when_the_action_fails():
    machine = PackMLMachine(initial=S.STARTING)

    def fail():
        raise OSError("drive did not enable")

    log = []
    machine.add_listener(log.append)
    assert run_acting_state(machine, {S.STARTING: fail}) is False
    assert machine.state is S.ABORTING
    assert "Starting action failed: drive did not enable" in log[-1].reason
    # Aborting is left only when its action succeeded: an unconfirmed stop stays in Aborting,
    # the failure goes to on_error, and the next pass completes it once the action succeeds.
    failures = []
    assert run_acting_state(machine, {S.ABORTING: fail}, on_error=lambda s, e: failures.append((s, str(e)))) is False
    assert machine.state is S.ABORTING and failures == [(S.ABORTING, "drive did not enable")]
    assert run_acting_state(machine, {S.ABORTING: lambda: None}) is True
    assert machine.state is S.ABORTED


def test_transitions_from_many_threads_are_delivered_once_and_in_order():
    machine = PackMLMachine(initial=S.IDLE)
    seen = []
    machine.add_listener(seen.append)
    barrier = threading.Barrier(4)

    def churn():
        barrier.wait()
        for _ in range(200):
            for cmd in ("abort", "clear", "reset", "start", "stop"):
                try:
                    machine.command(cmd)
                except SupervisorError:
                    pass
            try:
                run_acting_state(machine, {})
            except SupervisorError:
                pass

    threads = [threading.Thread(target=churn, name=f"churn-{i}") for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert not any(t.is_alive() for t in threads)
    assert [t.sequence for t in seen] == list(range(1, machine.sequence + 1))
    # Consecutive transitions chain: each starts where the previous ended.
    assert all(a.to_state is b.from_state for a, b in zip(seen, seen[1:]))


def test_wait_for_returns_or_times_out():
    machine = PackMLMachine(initial=S.RESETTING)
    timer = threading.Timer(0.05, lambda: machine.state_complete(S.RESETTING))
    timer.start()
    try:
        assert machine.wait_for([S.IDLE], timeout_s=5) is S.IDLE
    finally:
        timer.join()
    with pytest.raises(SupervisorError, match="timed out after 0.01 s waiting for Execute; in Idle"):
        machine.wait_for([S.EXECUTE], timeout_s=0.01)
