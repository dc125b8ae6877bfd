"""The control API's adapter on the cell (a dry-run cell, and one on recording
devices): serials, completion, E-stop from every state, manual-motion rules,
the controlled stop, the acting states' actions."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from cellctl.cell.controller import CellController
from cellctl.daemon.controller import ApiController, Controller
from cellctl.errors import InputError, SupervisorError
from cellctl.supervisor.packml import STATE_COMPLETE, TRANSITIONS, Command, PackMLMachine, State


def api_controller(machine: PackMLMachine | None = None, *, devices=None) -> ApiController:
    """The adapter on a cell that is not started (its acting states run in :func:`settle`)."""
    return ApiController(CellController(None, devices, cycle=False, machine=machine))


def settle(controller: ApiController, ticks: int = 5) -> None:
    for _ in range(ticks):
        controller.cell.tick()


def test_it_is_a_controller():
    assert isinstance(api_controller(), Controller)


@pytest.mark.parametrize(("state", "command"), sorted((s, c) for (s, c) in TRANSITIONS if c is not Command.ABORT))
def test_each_accepted_command_completes_in_the_state_it_leads_to(state, command):
    controller = api_controller(PackMLMachine(initial=state))
    serial = controller.command(command.name.lower())
    acting = TRANSITIONS[(state, command)]
    expected = acting if acting is State.EXECUTE else STATE_COMPLETE[acting]
    settle(controller, 1)
    result = controller.wait(serial, 1.0)
    assert (result["outcome"], result["state"], result["target"]) == ("done", expected.title, expected.title)


def test_serials_increase_and_an_unticked_command_times_out():
    controller = api_controller()
    first = controller.command("reset")
    result = controller.wait(first, 0.05)
    assert result["outcome"] == "timeout" and result["state"] == "Resetting" and "Idle" in result["reason"]
    settle(controller)
    second = controller.command("start")
    assert second > first
    settle(controller)
    assert controller.wait(second, 1)["outcome"] == "done"


def test_a_command_superseded_by_another_is_reported_failed():
    controller = api_controller(PackMLMachine(initial=State.IDLE))
    serial = controller.command("start")
    controller.machine.command(Command.ABORT, source="interlock", reason="E-stop chain open")
    settle(controller)
    result = controller.wait(serial, 1)
    assert result["outcome"] == "failed" and "E-stop chain open" in result["reason"]
    assert result["state"] == "Aborted"


def test_a_refused_command_raises_with_the_reason():
    with pytest.raises(SupervisorError, match="Start refused in state Stopped"):
        api_controller().command("start")


@pytest.mark.parametrize("state", list(State))
def test_estop_from_every_state_ends_aborted(state):
    controller = api_controller(PackMLMachine(initial=state))
    serial = controller.estop()
    settle(controller)
    assert controller.wait(serial, 1)["outcome"] == "done"
    assert controller.machine.state is State.ABORTED


def test_manual_motion_and_forcing_only_outside_production():
    controller = api_controller()
    for call in (lambda: controller.jog(joint="S1", step_deg=1.0), lambda: controller.home(None),
                 lambda: controller.force_output("valve_1", True)):
        with pytest.raises(SupervisorError, match="unit mode Production"):
            call()
    controller.command("mode", mode="manual")
    controller.jog(joint="S1", step_deg=-2.5)
    controller.home("W2")
    controller.force_output("valve_2", True)
    status = controller.status()
    assert status["joints_deg"]["S1"] == -2.5 and status["homed"]["W2"] and not status["homed"]["S1"]
    assert controller.io()["outputs"]["valve_2"] is True
    with pytest.raises(InputError, match="unknown joint 'J9'"):
        controller.jog(joint="J9", step_deg=1.0)
    with pytest.raises(SupervisorError, match="unknown output 'laser'"):
        controller.force_output("laser", True)


def test_controlled_stop_from_execute_stops_and_clears_outputs():
    controller = api_controller(PackMLMachine(initial=State.EXECUTE))
    controller.cell._output_table["valve_1"] = True
    assert controller.controlled_stop(timeout_s=2) == "Stopped"
    assert not any(controller.io()["outputs"].values())


class Recorder:
    """Stands in for one driver; records the calls the cell makes."""

    def __init__(self, name: str, calls: list[str], **replies) -> None:
        self._name, self._calls, self._replies = name, calls, replies

    def __getattr__(self, method: str):
        def call(*args, **kwargs):
            shown = ",".join([repr(a) for a in args] + [f"{k}={v!r}" for k, v in kwargs.items()])
            self._calls.append(f"{self._name}.{method}({shown})")
            return self._replies.get(method)
        return call


def recording_devices(calls: list[str]):
    """CellDevices on recording drivers (conveyor, coupler, servo); no item in the pads."""
    from cellctl.cell.devices import CellDevices

    inputs = SimpleNamespace(vacuum=(False,) * 4, estop_healthy=True, door_closed=True, air_pressure_ok=True,
                             reset_button=False, signals={})
    return CellDevices(conveyor=Recorder("conveyor", calls, faults=[]),
                       io=Recorder("io", calls, read_inputs=inputs, read_outputs={}),
                       servo=Recorder("servo", calls, states={}))


def test_with_devices_the_acting_states_act_and_abort_keeps_the_valves():
    calls: list[str] = []
    controller = api_controller(PackMLMachine(initial=State.EXECUTE), devices=recording_devices(calls))
    controller.command("abort")
    settle(controller)
    # Aborting: quick stop, belt stopped and confirmed; the valves untouched (a held item is not dropped).
    assert calls == ["servo.quick_stop()", "conveyor.stop()", "conveyor.wait_stopped(5.0)"]
    calls.clear()
    controller.command("clear")
    settle(controller)
    controller.command("reset")
    settle(controller)
    assert calls == ["io.set_output('compressor',True)", "conveyor.faults()", "servo.states()",
                     "servo.enable(timeout_s=5.0)"]
    calls.clear()
    controller.command("stop")
    settle(controller)
    # Stopping: the belt stopped and confirmed, then the outputs safe (vacuum read first).
    assert calls == ["conveyor.stop()", "conveyor.wait_stopped(5.0)", "io.read_inputs()", "io.safe_state(keep=[])"]
    assert controller.status()["devices"] == ["conveyor", "io", "servo"]
    controller.command("mode", mode="manual")
    controller.force_output("valve_3", True)
    assert calls[-1] == "io.set_output('valve_3',True)"


def test_without_the_servo_link_manual_motion_is_refused_by_name():
    calls: list[str] = []
    devices = recording_devices(calls)
    devices.servo = None
    controller = api_controller(devices=devices)
    controller.command("mode", mode="manual")
    with pytest.raises(SupervisorError, match="jogging refused: the servo link is not connected"):
        controller.jog(joint="S1", step_deg=1.0)
    with pytest.raises(SupervisorError, match="homing refused: the servo link is not connected"):
        controller.home(None)


def test_estop_aborts_even_when_the_quick_stop_fails():
    from cellctl.errors import DriverTimeoutError

    devices = recording_devices([])

    def broken_quick_stop() -> None:
        raise DriverTimeoutError("no answer within 0.1 s", device="servo")

    devices.servo.quick_stop = broken_quick_stop
    controller = api_controller(PackMLMachine(initial=State.EXECUTE), devices=devices)
    with pytest.raises(DriverTimeoutError):
        controller.estop()
    assert controller.machine.state is State.ABORTING
