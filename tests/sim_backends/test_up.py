"""``cellctl sim up``: the operator's whole day, as a script, against the
simulated devices and the daemon in their own processes (the real protocols);
and the argument errors of ``sim up`` / ``sim feed``."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from cellctl.cli import app, main

REPO = Path(__file__).resolve().parents[2]
JOINTS = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")
# The plant's speed: fast enough for a day in a few minutes, slow enough that a loaded
# 2-core machine keeps the streamed moves within their following-error bound.
SPEED = 2.0


def test_feed_without_a_running_sim_up_names_the_folder(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        main(["sim", "feed", "--state-dir", str(tmp_path), "--items", "2"])
    assert stop.value.code == 2
    expected = f"{tmp_path / 'up.json'}: not found: is `cellctl sim up --state-dir {tmp_path}` running?"
    assert expected in capsys.readouterr().err


@pytest.mark.parametrize(("args", "message"), [(["--speed", "0"], "--speed: must be in (0, 20]"),
                                                (["--feed", "-1"], "--feed: must be 0 or more")])
def test_up_argument_errors(args, message):
    result = CliRunner().invoke(app, ["sim", "up", *args])
    assert result.exit_code == 2 and message in result.output


class Day:
    """`cellctl sim up` in a subprocess and the operator's commands against it."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self.log = open(folder.parent / "sim-up.stderr", "wb")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "cellctl", "sim", "up", "--speed", str(SPEED), "--state-dir", str(folder), "--json"],
            cwd=REPO, stdout=subprocess.PIPE, stderr=self.log, stdin=subprocess.DEVNULL)
        box: dict[str, bytes] = {}
        reader = threading.Thread(target=lambda: box.setdefault("line", self.process.stdout.readline()), daemon=True)
        reader.start()
        reader.join(240.0)
        assert box.get("line"), f"no JSON line from sim up; see {self.log.name}"
        self.up = json.loads(box["line"])
        self.env = {**os.environ, "CELLCTL_SOCKET": self.up["socket"]}

    def cli(self, *args: str, timeout_s: float = 600.0) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "cellctl", *args], cwd=REPO, env=self.env, capture_output=True,
                              text=True, timeout=timeout_s)

    def ok(self, *args: str, timeout_s: float = 600.0) -> str:
        result = self.cli(*args, timeout_s=timeout_s)
        assert result.returncode == 0, f"cellctl {' '.join(args)}: rc {result.returncode}\n{result.stdout}{result.stderr}"
        return result.stdout

    def status(self) -> dict:
        return json.loads(self.ok("status", "--json"))

    def truth(self) -> dict:
        with urllib.request.urlopen(self.up["cameras"] + "/truth", timeout=15.0) as reply:
            return json.loads(reply.read())

    def plant_items(self) -> dict[str, str]:
        return {item["id"]: item["state"] for item in self.truth()["items"]}

    def wait_plant(self, predicate, timeout_s: float, what: str) -> dict[str, str]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            items = self.plant_items()
            if predicate(items):
                return items
            time.sleep(0.2)
        raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}: {self.plant_items()}")

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(30.0)
        self.process.stdout.close()
        self.log.close()


def inside_safe_volume(points_mm) -> bool:
    from cellctl.kinematics.config import load_arm_config

    box = load_arm_config(REPO / "config" / "arm.yaml").workspace.safe_volume
    points = np.asarray(points_mm, dtype=float)
    return bool(np.all(points >= box.min_mm) and np.all(points <= box.max_mm))


@pytest.mark.slow
def test_the_operators_day_against_sim_up(tmp_path):
    day = Day(tmp_path / "state")
    feeder = None
    try:
        assert set(day.up) >= {"socket", "ledger", "conveyor", "io", "servo", "cameras"}
        assert day.up["socket"].startswith(str(tmp_path / "state"))
        # Maintenance: homing ends in the home posture, inside the safe volume (the plant's truth).
        day.ok("mode", "maintenance")
        out = day.ok("home", "--all")
        assert "Home all: serial" in out and "done" in out
        status = day.status()
        assert all(status["homed"].values()), status["homed"]
        truth = day.truth()
        assert inside_safe_volume(truth["pads_mm"]), truth["pads_mm"]
        assert truth["safety"]["position_outside_safe_volume"] == 0
        for joint in JOINTS:  # every joint jogs from there, both ways
            day.ok("jog", "joint", joint, "5")
            day.ok("jog", "joint", joint, "-5")
        if day.cli("teach", "--help").returncode == 0:
            taught = day.ok("teach", "home")
            assert "home" in taught
        # Production: three items; Stop while the arm carries the second.
        day.ok("mode", "production")
        day.ok("reset", "--timeout", "30")
        day.ok("start", "--timeout", "30")
        feed_log = open(tmp_path / "sim-feed.log", "wb")
        feeder = subprocess.Popen([sys.executable, "-m", "cellctl", "sim", "feed", "--state-dir", str(day.folder),
                                   "--items", "3"], cwd=REPO, stdout=feed_log, stderr=subprocess.STDOUT,
                                  stdin=subprocess.DEVNULL)
        feed_log.close()

        def second(items):
            return next((state for item, state in items.items() if "-002-" in item), None)

        day.wait_plant(lambda items: second(items) == "held", 400.0, "the second item in the pads")
        out = day.ok("stop", "--timeout", "120")
        assert "done, state Stopped" in out, out
        assert day.status()["state"] == "Stopped"
        assert second(day.plant_items()) == "in_box"  # finished, not left in the pads
        assert not day.status()["attention"] or all("pad" not in a["what"] for a in day.status()["attention"])
        day.ok("reset", "--timeout", "30")
        day.ok("start", "--timeout", "30")
        items = day.wait_plant(lambda items: len(items) == 3 and set(items.values()) == {"in_box"}, 400.0,
                               "all three items in their boxes")
        assert feeder.wait(60.0) == 0
        records = []  # `items --json`: JSON lines (or one list), the daemon's ledger
        for line in day.ok("items", "--json").splitlines():
            if line.strip():
                value = json.loads(line)
                records += value if isinstance(value, list) else value.get("items", [value])
        assert [r.get("state") for r in records] == ["placed"] * 3, records
        # SIGTERM: the daemon's controlled stop, the devices closed, exit 0.
        day.process.send_signal(signal.SIGTERM)
        assert day.process.wait(120.0) == 0
        assert not Path(day.up["socket"]).exists() or not (day.folder / "up.json").exists()
        assert len(items) == 3
    finally:
        if feeder is not None and feeder.poll() is None:
            feeder.kill()
            feeder.wait(10.0)
        day.close()


def test_the_docs_show_sim_up_and_how_to_point_the_daemon_at_sim_serve():
    install = (REPO / "docs" / "install.md").read_text()
    readme = (REPO / "README.md").read_text()
    assert "not integrated yet" not in install.lower()
    assert "cellctl sim up" in install and "cellctl sim feed" in install
    # Pointing a daemon at `sim serve` by hand: the pty for the servo, the items on the belt.
    assert "servo.channel: /dev/pts/N" in install and "POST <cameras>/items" in install
    assert "cellctl sim up" in readme.split("### The simulated cell", 1)[1].split("###", 1)[0]
