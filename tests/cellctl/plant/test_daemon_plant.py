"""The daemon with ``mqtt:`` and ``opcua:`` sections: what mosquitto_sub and node-opcua see of it."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
import yaml

from cellctl.plant.settings import hash_password
from tests.cellctl.daemon.conftest import REPO, Daemon, cli_json

from .conftest import NEEDS_MOSQUITTO, Subscriber, cell_file, free_port, retained
from tests.cellctl.daemon.conftest import socket_folder  # noqa: F401  (fixture)
from .test_opcua import PARTS, _node_client

pytestmark = [NEEDS_MOSQUITTO, pytest.mark.skipif(isinstance(PARTS, str), reason=str(PARTS))]


def _config(folder, broker, endpoint: str) -> Path:
    return cell_file(folder, mqtt={"url": broker.url, "site": "hall-2", "cell": "cell-4", "status_period_s": 0.2},
                     opcua={"endpoint": endpoint, "nodeset": str(PARTS[0]), "cell": "cell-4",
                            "users": {"olga": {"role": "operator",
                                               "password_hash": hash_password("pw", iterations=1000)}}})


def test_the_daemon_publishes_its_state_and_serves_packml(broker, tmp_path, socket_folder):
    peer = Subscriber(broker, "cellctl/+/+/events", tmp_path / "sub.txt")
    endpoint = f"opc.tcp://127.0.0.1:{free_port()}/cellctl/"
    daemon = Daemon(tmp_path, socket_folder, config=_config(tmp_path, broker, endpoint), start_timeout_s=90)
    try:
        assert daemon.cli("reset").returncode == 0
        events = peer.wait_for(lambda e: any(x["event"] == "state" and x["to"] == "Idle" for x in e))
        status = cli_json(daemon.cli("status", "--json"))
        seen = _node_client(daemon_settings(endpoint))
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            state = json.loads(dict(retained(broker, "cellctl/hall-2/cell-4/state")).get(
                "cellctl/hall-2/cell-4/state", "{}"))
            if state.get("state") == "Idle":
                break
            time.sleep(0.1)
    finally:
        code = daemon.stop()
        peer.close()
    assert code == 0, daemon.log_text()[-3000:]
    assert [(e["from"], e["to"]) for e in events if e["event"] == "state"][:2] == [("Stopped", "Resetting"),
                                                                                  ("Resetting", "Idle")]
    assert status["state"] == "Idle" and seen["state_current"] == status["state_current"] == 4
    assert "BadUserAccessDenied" in seen["stop_call"]
    assert state["state"] == "Idle"
    assert retained(broker, "cellctl/hall-2/cell-4/status") == [("cellctl/hall-2/cell-4/status", "offline")]
    audit = [json.loads(line) for line in (tmp_path / "audit.jsonl").read_text().splitlines()]
    assert any(e["user"] == "opcua:anonymous" and e["outcome"] == "refused" for e in audit)


def daemon_settings(endpoint: str):
    from types import SimpleNamespace

    return SimpleNamespace(endpoint=endpoint, cell="cell-4")


@pytest.mark.parametrize("section, key, value, line", [
    ("mqtt", "cell", "cell/4", "{path}: mqtt.cell: must be 1-64 letters, digits, '-', '_' or '.' "
                               "(a topic level: no '/', '+' or '#') (got 'cell/4')"),
    ("opcua", "nodeset", "/nowhere/PackML.xml", "opcua.nodeset: /nowhere/PackML.xml: no such file (the PackML model "
                                                "Opc.Ua.PackML.NodeSet2.xml; docs/install.md says how to get it)"),
])
def test_a_bad_plant_section_stops_the_daemon_with_one_line(tmp_path, socket_folder, broker, section, key, value,
                                                            line):
    import subprocess
    import sys

    path = _config(tmp_path, broker, f"opc.tcp://127.0.0.1:{free_port()}/")
    data = yaml.safe_load(path.read_text())
    data[section][key] = value
    path.write_text(yaml.safe_dump(data))
    done = subprocess.run([sys.executable, "-m", "cellctl", "daemon", "--dry-run", "--config", str(path),
                           "--socket", str(socket_folder / "control.sock"), "--audit", str(tmp_path / "audit.jsonl"),
                           "--ledger", str(tmp_path / "ledger.sqlite3")], cwd=REPO, capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [f"cellctl: error: {line.format(path=path)}"]


def test_state_events_survive_a_broker_away_and_a_sigkilled_daemon(broker, tmp_path, socket_folder):
    import signal
    import sqlite3

    peer = Subscriber(broker, "cellctl/+/+/events", tmp_path / "sub.txt")
    time.sleep(0.3)
    config = cell_file(tmp_path, mqtt={"url": broker.url, "site": "hall-2", "cell": "cell-4"})
    broker.stop()
    first = Daemon(tmp_path, socket_folder, config=config, start_timeout_s=90)
    try:
        assert first.cli("reset", "--json").returncode == 0
        assert cli_json(first.cli("status", "--json"))["state"] == "Idle"
    finally:
        first.stop(sig=signal.SIGKILL)
    with sqlite3.connect(f"file:{tmp_path / 'ledger.sqlite'}?mode=ro", uri=True) as raw:
        waiting = [row[0] for row in raw.execute("SELECT event_id FROM outbox ORDER BY seq")]
    assert len(waiting) >= 2  # Stopped -> Resetting -> Idle, never sent
    broker.start()
    (tmp_path / "notify.sock").unlink()  # the listener's of the first daemon
    second = Daemon(tmp_path, socket_folder, config=config, start_timeout_s=90)
    try:
        events = peer.wait_for(lambda e: set(waiting) <= {x["id"] for x in e}, timeout_s=30)
    finally:
        assert second.stop() == 0
        peer.close()
    unique = list({e["id"]: e for e in events}.values())
    assert [e["id"] for e in unique][:len(waiting)] == waiting  # the first daemon's, first, in order, once
    assert [(e["from"], e["to"]) for e in unique[:2]] == [("Stopped", "Resetting"), ("Resetting", "Idle")]
