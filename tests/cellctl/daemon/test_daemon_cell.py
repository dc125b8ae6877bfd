"""The daemon hosts the whole cell: the real daemon process on the simulated
devices (``cellctl sim serve`` in its own process, every driver over its real
protocol) runs the pick cycle in Execute, driven through the operator CLI.

One item goes from the belt's entry into its own box; the ledger, the
metrics endpoint and the plant's truth agree; the attention list tells the
operator what an E-stop needs; SIGTERM ends in a controlled stop (exit 0).
"""

from __future__ import annotations

import json
import signal
import time
import urllib.request

import pytest

from tests.cellctl.daemon.conftest import SimCell, cli_json as _json, start_production, wait_for as _wait

PLANT_SPEED = 2.0



@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    sim_cell = SimCell(tmp_path_factory.mktemp("sim"), speed=PLANT_SPEED)
    yield sim_cell
    sim_cell.close()


def test_the_daemon_runs_the_pick_cycle(cell, tmp_path, socket_folder):
    daemon = cell.daemon(tmp_path / "daemon", socket_folder, extra=("--metrics-port", "0"))
    try:
        status = _json(daemon.cli("status", "--json"))
        assert status["dry_run"] is False and status["state"] == "Stopped"
        assert status["devices"] == ["conveyor", "io", "servo"]
        assert "cycle" in status and status["cycle"]["items_done"] == 0

        for step in (("mode", "production"), ("reset",)):
            result = daemon.cli(*step, "--json", timeout_s=60)
            assert _json(result)["outcome"] == "done", result.stdout
        assert start_production(daemon)["outcome"] == "done"
        assert _json(daemon.cli("status", "--json"))["state"] == "Execute"

        cell.sim.post("/items", {"cloth": 3, "id": "daemon-item-1", "x_mm": -700.0, "y_mm": -1500.0,
                                 "theta_deg": 5.0})

        def placed():
            truth = cell.sim.truth()
            item = next((i for i in truth["items"] if i["id"] == "daemon-item-1"), None)
            return item if item and item["state"] in ("in_box", "in_reject", "fallen") else None

        try:
            item = _wait(placed, 240.0, "the item reached a box")
        except AssertionError as err:
            raise AssertionError(f"{err}\nstatus: {daemon.cli('status', '--json').stdout}\n"
                                 f"truth: {cell.sim.truth()['items']}\nlog:\n{daemon.log_text()[-6000:]}") from None
        assert item["state"] == "in_box", item

        from cellctl.daemon.client import ControlClient

        def final_records():
            with ControlClient(daemon.socket_path) as client:
                records = client.call({"cmd": "items", "limit": 10})["items"]
            return records if records and records[-1]["state"] not in ("placing", "held") else None

        records = _wait(final_records, 60.0, "the ledger recorded the place")
        assert [r["state"] for r in records] == ["placed"], records
        assert records[0]["box"] is not None

        def metrics_with_item():
            # The cycle counts the item once the arm is back at the observation pose.
            text = urllib.request.urlopen(daemon.metrics_url(), timeout=5).read().decode()
            return text if 'cellctl_items_total{state="placed"} 1.0' in text else None

        metrics = _wait(metrics_with_item, 60.0, "the metrics counted the item")
        assert "cellctl_cycle_seconds_count 1.0" in metrics
        recognitions = [line for line in metrics.splitlines() if line.startswith("cellctl_recognition_seconds_count")]
        assert recognitions and float(recognitions[0].split()[-1]) >= 1
        assert cell.sim.truth()["motion_while_estop_open"] == 0

        # An E-stop: Aborted, and the attention list says what to do.
        cell.sim.post("/safety", {"estop_healthy": False})
        daemon.notify.wait_for("STATUS", "PackML Aborted (9), mode Production", timeout_s=20)
        attention = _json(daemon.cli("status", "--json"))["attention"]
        assert any("E-stop" in finding["what"] and "reset button" in finding["do"] for finding in attention), attention
        human = daemon.cli("status")
        assert "E-stop chain is open" in human.stdout
        cell.sim.post("/safety", {"estop_healthy": True})
        _wait(lambda: "reset button" in json.dumps(_json(daemon.cli("status", "--json"))["attention"]), 10.0,
              "the attention list asks for the reset button once the chain is closed")
        cell.sim.post("/safety", {"reset_button": True})
        time.sleep(0.3)
        cell.sim.post("/safety", {"reset_button": False})
        # The button's rising edge acknowledges the trip and clears the abort.
        _wait(lambda: _json(daemon.cli("status", "--json"))["state"] == "Stopped", 20.0, "Stopped after the reset button")

        daemon.process.send_signal(signal.SIGTERM)
        assert daemon.process.wait(60) == 0, daemon.log_text()[-3000:]
    finally:
        daemon.stop()
