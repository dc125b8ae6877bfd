"""What the operator's commands print, against a stand-in daemon: homing's progress
per joint and its configured timeout, a jog the deadman stopped, the status
table (joints, tool pose, homed, the cycle's item and step)."""

from __future__ import annotations

import re
from types import SimpleNamespace

import pytest

from cellctl.cli import common, homing, ops
from tests.cellctl.cli_run import run

JOINTS = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")


class HomingDaemon:
    """A homing that takes ``takes_s`` of a fake clock; every wait advances the clock by its timeout."""

    def __init__(self, *, takes_s: float, timeout_s: float) -> None:
        self.now, self.takes_s, self.timeout_s = 0.0, takes_s, timeout_s
        self.waits: list[float] = []

    def __call__(self, path):  # the ControlClient class
        return self

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return None

    def monotonic(self) -> float:
        return self.now

    def joints(self) -> dict[str, str]:
        # One joint after the other, a seventh of the homing each; the moves to the home posture at the end.
        done = int(7 * min(self.now, self.takes_s) / self.takes_s)
        steps = {name: "referenced" if n < done else "searching the home switch" if n == done else "waiting"
                 for n, name in enumerate(JOINTS)}
        return {name: "at the home posture" for name in JOINTS} if self.now >= self.takes_s else steps

    def call(self, request):
        if request["cmd"] == "status":
            return {"status": {"homing_timeout_s": self.timeout_s, "homing_joints": self.joints()}}
        assert request == {"cmd": "home", "joint": None}
        return {"serial": 7}

    def wait(self, serial, timeout_s):
        self.waits.append(timeout_s)
        self.now += timeout_s
        if self.now >= self.takes_s:
            return {"serial": serial, "outcome": "done", "state": "Stopped"}
        return {"serial": serial, "outcome": "timeout", "state": "Stopped",
                "reason": f"home all still running after {timeout_s:g} s (homing)"}


@pytest.fixture
def homing_daemon(monkeypatch):
    def make(**kwargs):
        daemon = HomingDaemon(**kwargs)
        monkeypatch.setattr(homing, "ControlClient", daemon)
        monkeypatch.setattr(homing, "time", SimpleNamespace(monotonic=daemon.monotonic))
        return daemon
    return make


def test_home_all_waits_as_long_as_the_configuration_allows_and_shows_each_joint(capsys, homing_daemon):
    daemon = homing_daemon(takes_s=57.0, timeout_s=140.0)  # far beyond a fixed 10 s default
    code, out, err = run(capsys, "home", "--all", "--socket", "/x.sock")
    assert code == 0, err
    assert out.strip() == "Home all: serial 7 done, state Stopped after 57 s"
    # Not a terminal: one line per change of a joint's step, in words.
    for joint in JOINTS:
        assert f"Home all: {joint} searching the home switch" in err
        assert f"Home all: {joint} at the home posture" in err
    assert err.count("Home all: S1 searching the home switch") == 1
    assert max(daemon.waits) <= homing.POLL_S


def test_home_all_gives_up_at_the_configured_timeout_in_words(capsys, homing_daemon):
    daemon = homing_daemon(takes_s=57.0, timeout_s=30.0)
    code, out, err = run(capsys, "home", "--all", "--socket", "/x.sock")
    assert code == 1
    assert 29.5 <= daemon.now <= 31.0
    assert "still running after" in err and "?" not in err


def test_a_jog_the_deadman_stopped_fails_with_the_deadmans_reason():
    ended = "the deadman stopped it: no keep-alive within the deadman time"
    failure = ops._jog_failure("S2", 3.1, 4, {"number": 4, "ended": ended}, "")
    assert failure == f"jog S2: {ended}"
    # A jog the operator's jog stop ended, and that moved, is no failure.
    assert ops._jog_failure("S2", 3.1, 4, {"number": 4, "ended": "stopped by jog stop"}, "") == ""


def test_the_status_table_shows_joints_tool_pose_homed_inputs_and_the_cycle(monkeypatch):
    monkeypatch.setattr(common.console, "width", 160)
    status = {
        "state": "Execute", "state_current": 6, "unit_mode": "Production", "in_state_s": 12.0,
        "valid_commands": ["stop", "hold", "abort"], "devices": ["servo", "io"],
        "homed": dict.fromkeys(JOINTS, True), "joints_deg": dict(zip(JOINTS, (0.0, -26.5, 0, -66.2, -180, 87.4, 0))),
        "tool_pose": {"x_mm": -700.04, "y_mm": 0.0, "z_mm": 515.0, "roll_deg": 180.0, "pitch_deg": 0.0,
                      "yaw_deg": 0.0},
        "drives_enabled": True,
        "inputs": {"vacuum": [True, True, True, True], "air_pressure_ok": True, "estop_healthy": True,
                   "door_closed": True},
        "cycle": {"item": "item-3f2a", "step": "place", "items_done": 2, "last_error": ""},
    }
    with common.console.capture() as captured:
        common.console.print(ops._status_table(status))
    rows = dict(re.split(r"\s{2,}", line.strip(), maxsplit=1) for line in captured.get().splitlines())
    assert rows["homed"] == "all"
    assert rows["joints (deg)"].startswith("S1 +0.00  S2 -26.50  S3 +0.00  E1 -66.20")
    assert rows["tool (pad centre)"] == "x -700.0  y 0.0  z 515.0 mm  roll 180.0  pitch 0.0  yaw 0.0 deg"
    assert rows["inputs"] == "E-stop chain closed, door closed, air pressure ok, vacuum on pad(s) 1, 2, 3, 4"
    assert rows["cycle item"] == "item-3f2a (step place)" and rows["last cycle error"] == "none"
