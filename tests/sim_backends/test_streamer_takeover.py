"""The daemon killed while the arm moves: the servo streamer stops the arm, the restarted daemon takes over.

The simulated devices (`cellctl sim serve`) and `cellctl daemon` each in
their own process, the daemon driving the arm through the servo streamer it
spawned (``servo.backend: streamer``, as every simulated run does).  The
plant's truth is the judge: where the pads are, and the following-error
faults its drives latched.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from sim_backends.harness.configs import absolute_encoder_cell, daemon_config, run_config
from sim_backends.harness.processes import DaemonProcess, SimProcess
from sim_backends.run import RunOptions
from tests.cellctl.daemon.conftest import wait_for

REPO = Path(__file__).resolve().parents[2]
SPEED = 2.0


def _pads(sim: SimProcess) -> np.ndarray:
    return np.asarray(sim.truth()["pads_mm"], dtype=float)


def test_a_daemon_killed_mid_move_leaves_the_arm_stopped_and_the_next_daemon_moves_it(tmp_path):
    cell = absolute_encoder_cell(tmp_path, REPO / "config")
    config = run_config(RunOptions(config=cell, speed=SPEED, out=tmp_path), tmp_path)
    sim = SimProcess(config, SPEED, tmp_path / "sim-serve.log")
    daemons: list[DaemonProcess] = []
    try:
        path = daemon_config(config, sim.urls, tmp_path)
        daemons.append(DaemonProcess(path, tmp_path, tmp_path / "ledger.sqlite3", SPEED, 1))
        first = daemons[0]
        assert first.command("mode", 10.0, mode="maintenance")["outcome"] == "done"
        assert first.command("home", 120.0, joint=None)["outcome"] == "done"
        assert first.command("jog_joint", 60.0, joint="S1", step_deg=5.0)["outcome"] == "done"
        # A long step of S1 (30 deg at jog speed); the daemon dies half way.
        first.command("jog_joint", joint="S1", step_deg=-30.0)
        before = _pads(sim)
        wait_for(lambda: np.max(np.abs(_pads(sim) - before)) > 20.0, 60.0, "the arm moving", poll_s=0.1)
        first.kill()
        # The streamer stops it, jerk-limited: the pads come to rest, no drive faulted.
        time.sleep(1.0)
        rest = _pads(sim)
        time.sleep(1.0)
        assert np.max(np.abs(_pads(sim) - rest)) < 0.5, "the arm still moves after its daemon was killed"
        assert sim.truth()["following_error_faults"] == 0
        # The restarted daemon takes the streamer over and moves the arm.
        daemons.append(DaemonProcess(path, tmp_path, tmp_path / "ledger.sqlite3", SPEED, 2))
        second = daemons[1]
        status = second.status()
        assert all(status["homed"].values()), status["homed"]
        for command, fields in (("mode", {"mode": "maintenance"}), ("reset", {})):
            second.command(command, 30.0, **fields)
        assert second.command("jog_joint", 60.0, joint="S1", step_deg=5.0)["outcome"] == "done", \
            second.status().get("attention")
        assert np.max(np.abs(_pads(sim) - rest)) > 5.0  # it moved: the new daemon owns the arm
        assert sim.truth()["following_error_faults"] == 0
    finally:
        for daemon in daemons:
            if daemon.alive():
                daemon.terminate()
        sim.close()
