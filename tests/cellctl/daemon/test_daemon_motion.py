"""Homing and jogging through the REAL daemon hosting the whole cell on
``cellctl sim serve`` (every device over its real protocol), driven with the
operator's CLI: Maintenance mode, home all, a joint step, a Cartesian step, a
continuous jog with keep-alives, and the refusal in Production mode.

The cell file is config/cell.sim.yaml with absolute encoders on every joint:
homing reads the position (nothing moves), so the arm stays at the sim's
observation pose and the test stays short (switch homing at 0.1 rad/s takes
about 45 s; tests/cellctl/motion/test_homing.py covers it), and a 0.5 s jog
deadman (tests/cellctl/daemon/test_motion.py checks the deadman itself)."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import pytest

from cellctl.daemon.client import ControlClient
from sim_backends.harness.configs import absolute_encoder_cell as harness_absolute_encoder_cell
from tests.cellctl.daemon.conftest import PYTHON, REPO, Daemon

pytestmark = pytest.mark.timeout(180)


def absolute_encoder_cell(folder: Path) -> Path:
    """config/cell.sim.yaml with absolute encoders on every joint (the harness's)."""
    return harness_absolute_encoder_cell(folder, REPO / "config", jog_keepalive_timeout_s=0.5)


@pytest.fixture
def cell_daemon(tmp_path):
    from sim_backends.harness.configs import daemon_config, run_config
    from sim_backends.harness.processes import SimProcess
    from sim_backends.run import RunOptions

    socket_folder = Path(tempfile.mkdtemp(prefix="cellctl-sock-"))
    options = RunOptions(config=absolute_encoder_cell(tmp_path), speed=1.0)
    sim = SimProcess(run_config(options, tmp_path), 1.0, tmp_path / "sim-serve.log")
    daemon = None
    try:
        config = daemon_config(tmp_path / "cell.run.yaml", sim.urls, tmp_path)
        (tmp_path / "daemon").mkdir()
        daemon = Daemon(tmp_path / "daemon", socket_folder, config=config, dry_run=False,
                        extra=("--plant-speed", "1.0"), start_timeout_s=120.0)
        yield daemon
    finally:
        if daemon is not None:
            daemon.stop()
        sim.close()
        shutil.rmtree(socket_folder, ignore_errors=True)


def _ok(result) -> str:
    assert result.returncode == 0, f"exit {result.returncode}: {result.stdout}{result.stderr}"
    return result.stdout


def _status(daemon) -> dict:
    return json.loads(_ok(daemon.cli("status", "--json")))


def _api_status(daemon) -> dict:
    """The status over the socket from this process (no CLI start-up per poll)."""
    with ControlClient(daemon.socket_path) as client:
        return client.call({"cmd": "status"})["status"]


def test_home_and_jog_through_the_daemon_and_refused_in_production(cell_daemon):
    daemon = cell_daemon
    assert _status(daemon)["motion"] == "idle"
    _ok(daemon.cli("mode", "maintenance"))

    _ok(daemon.cli("home", "--all", "--timeout", "60"))
    status = _api_status(daemon)
    assert all(status["homed"].values()) and set(status["homed"]) == {"S1", "S2", "S3", "E1", "E2", "W1", "W2"}
    assert status["motion_error"] == ""

    before = status["joints_deg"]
    out = _ok(daemon.cli("jog", "joint", "S1", "5"))
    assert "done" in out
    after = _api_status(daemon)["joints_deg"]
    assert after["S1"] - before["S1"] == pytest.approx(5.0, abs=0.2)
    assert all(after[j] == pytest.approx(before[j], abs=0.2) for j in before if j != "S1")

    assert "done" in _ok(daemon.cli("jog", "cart", "z", "10", "--frame", "world"))

    # Continuous: keep-alives every 0.1 s for half a second, then jog_stop.
    before = _api_status(daemon)["joints_deg"]["S1"]
    out = _ok(daemon.cli("jog", "joint", "S1", "--continuous", "-5", "--for", "0.5"))
    assert "stopped" in out
    status = _api_status(daemon)
    assert status["motion"] == "idle"
    assert -5.0 * 0.8 < status["joints_deg"]["S1"] - before < -0.5  # -5 deg/s for ~0.5 s, ramps included

    # Ctrl-C during a long continuous jog: jog_stop at once, exit 130.
    jog = subprocess.Popen([PYTHON, "-m", "cellctl", "jog", "joint", "S1", "--continuous", "5", "--for", "20",
                            "--socket", str(daemon.socket_path)], cwd=REPO, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 20.0
        while _api_status(daemon)["motion"] != "jogging":
            assert time.monotonic() < deadline and jog.poll() is None, "the continuous jog never started"
            time.sleep(0.1)
        jog.send_signal(signal.SIGINT)
        out, err = jog.communicate(timeout=10)
    finally:
        if jog.poll() is None:
            jog.kill()
            jog.communicate()
    assert jog.returncode == 130 and "interrupted (Ctrl-C)" in out, (out, err)
    status = _api_status(daemon)
    assert status["motion"] == "idle"

    # The operator's human status: the attention list and the cycle's count.
    human = _ok(daemon.cli("status"))
    assert "items done" in human
    assert "Nothing needs your attention." in human or status["attention"]

    # Resolving an item the ledger does not have: refused, one line.
    refused = daemon.cli("resolve", "item-0123456789abcdef", "--outcome", "rejected", "--note", "torn bag")
    assert refused.returncode == 1 and "item-0123456789abcdef" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1

    _ok(daemon.cli("mode", "production"))
    refused = daemon.cli("jog", "joint", "S1", "5")
    assert refused.returncode == 1
    assert "jogging refused in unit mode Production" in refused.stderr
    assert _api_status(daemon)["joints_deg"]["S1"] == pytest.approx(status["joints_deg"]["S1"], abs=0.2)
