"""``wait`` says in words what a command still waits for (no placeholder)."""

from __future__ import annotations

from cellctl.cell.controller import CellController
from cellctl.daemon.controller import ApiController
from cellctl.supervisor.packml import PackMLMachine, State, UnitMode


def test_a_motion_that_has_not_ended_names_itself_not_a_state():
    api = ApiController(CellController(None, None, cycle=False))
    serial = api._motion("home all", lambda done: None)  # a homing that has not ended yet
    result = api.wait(serial, 0.05)
    assert result["outcome"] == "timeout"
    assert result["reason"] == "home all still running after 0.05 s"
    assert "?" not in result["reason"]


def test_a_state_not_reached_names_it_and_the_state_the_machine_is_in():
    api = ApiController(CellController(None, None, cycle=False,
                                       machine=PackMLMachine(initial=State.STOPPED, mode=UnitMode.PRODUCTION)))
    serial = api.command("reset")  # nobody completes Resetting here
    result = api.wait(serial, 0.05)
    assert result["outcome"] == "timeout"
    assert result["reason"] == "not in Idle after 0.05 s (the machine is in Resetting)"
