"""The real daemon against the simulated cell (``cellctl sim serve``): it
connects the conveyor and the I/O coupler before READY=1, the interlock loop
aborts on the plant's E-stop, and SIGTERM leaves the outputs in their safe
state.  The servo link is left out (``--no-servo``) to keep the test light on
a shared CI machine; it connects the same way (see the module docstring of
cellctl.cell.devices)."""

from __future__ import annotations

import json
import signal
import subprocess
import urllib.request
from pathlib import Path

import pytest
import yaml

from drivers.io.config import IOConfig
from drivers.io.modbus import ModbusDigitalIO
from tests.cellctl.daemon.conftest import PYTHON, REPO, Daemon

SIM_START_TIMEOUT_S = 60


@pytest.fixture
def sim_cell(tmp_path):
    """``cellctl sim serve`` and a cell file pointing at its devices.

    The coupler's watchdog is set to 30 s (in the simulated coupler and the
    driver), so outputs found safe after the daemon exits were put there by
    the daemon, not by the watchdog."""
    config = yaml.safe_load((REPO / "config" / "cell.sim.yaml").read_text())
    config["cameras"]["calibration"] = str(REPO / "config" / "cameras.yaml")
    config["arm_file"] = str(REPO / "config" / "arm.yaml")
    config["io"]["watchdog_s"] = 30.0
    sim_file = tmp_path / "sim.yaml"
    sim_file.write_text(yaml.safe_dump(config))
    process = subprocess.Popen([PYTHON, "-m", "cellctl", "sim", "serve", "--config", str(sim_file)],
                               cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        urls = json.loads(process.stdout.readline())
        config["conveyor"]["url"] = urls["conveyor"]
        config["io"]["url"] = urls["io"]
        path = tmp_path / "cell.yaml"
        path.write_text(yaml.safe_dump(config))
        yield path, urls
    finally:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(20)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5)
        process.stdout.close()


def _post(url: str, body: dict) -> None:
    request = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST",
                                     headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=5) as response:
        assert response.status in (200, 201, 204)


def _json(result) -> dict:
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def test_the_daemon_drives_the_simulated_cell(sim_cell, tmp_path, socket_folder):
    config, urls = sim_cell
    (tmp_path / "daemon").mkdir()
    daemon = Daemon(tmp_path / "daemon", socket_folder, config=config, dry_run=False, extra=("--no-servo",))
    try:
        status = _json(daemon.cli("status", "--json"))
        assert status["dry_run"] is False and status["devices"] == ["conveyor", "io"]
        io = _json(daemon.cli("io", "--json"))
        assert io["inputs"]["estop_healthy"] is True and io["outputs"]["compressor"] is False

        # Forcing goes to the coupler (Maintenance mode, at rest).
        assert _json(daemon.cli("mode", "maintenance", "--json"))["outcome"] == "done"
        assert _json(daemon.cli("io", "--force", "compressor=1", "--json"))["outcome"] == "done"
        assert _json(daemon.cli("io", "--json"))["outputs"]["compressor"] is True
        refused = daemon.cli("jog", "joint", "S1", "5")
        assert refused.returncode == 1 and "jogging refused: the servo link is not connected" in refused.stderr

        # The plant's E-stop chain opens: the interlock loop aborts the machine.
        _post(urls["faults_url"], {"kind": "estop"})
        daemon.notify.wait_for("STATUS", "PackML Aborted (9), mode Maintenance", timeout_s=10)
        assert _json(daemon.cli("status", "--json"))["state"] == "Aborted"
        clear = daemon.cli("clear")  # chain still open: the interlock guard refuses
        assert clear.returncode == 1 and "Clear refused" in clear.stderr
        # The abort stopped motion but left the outputs alone (a held item stays held).
        assert _json(daemon.cli("io", "--json"))["outputs"]["compressor"] is True

        daemon.process.send_signal(signal.SIGTERM)
        assert daemon.process.wait(20) == 0, daemon.log_text()
    finally:
        daemon.stop()
    # Controlled stop on the way out: every output in its safe state (off).
    coupler = ModbusDigitalIO(IOConfig(url=urls["io"], watchdog_s=30.0), keepalive=False)
    try:
        assert not any(coupler.read_outputs().values())
    finally:
        coupler.close()
