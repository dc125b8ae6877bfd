"""``cellctl plant status``: several cells on one broker, read from its retained messages."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

from cellctl.ledger import Ledger
from cellctl.ledger.outbox import Outbox
from cellctl.plant.mqtt import Publisher
from cellctl.plant.settings import MqttSettings
from cellctl.plant.tags import cell_tags

from .conftest import NEEDS_MOSQUITTO, Mosquitto, retained

pytestmark = NEEDS_MOSQUITTO
STATES = {"cell-1": ("Execute", 6), "cell-2": ("Held", 11), "cell-3": ("Aborted", 9)}


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "cellctl", "plant", "status", *args], capture_output=True,
                          text=True, timeout=60, env={**os.environ, "COLUMNS": "200"})


def test_three_cells_on_one_broker_are_listed_with_their_states(broker: Mosquitto, tmp_path):
    publishers, ledgers = [], []
    try:
        for n, (cell, (state, number)) in enumerate(STATES.items()):
            book = Ledger.open(tmp_path / f"{cell}.sqlite3")
            ledgers.append(book)
            for k in range(n + 1):
                book.add_item(f"{cell}-item-{k}")
                book.reject(f"{cell}-item-{k}", "torn")
            status = {"state": state, "state_current": number, "unit_mode": "Production", "unit_mode_current": 1}
            settings = MqttSettings(url=broker.url, site="hall-2", cell=cell, status_period_s=0.1)
            source = lambda status=status, book=book: cell_tags(status, book.item_counts())  # noqa: E731
            publishers.append(Publisher(settings, Outbox(book), tags=source).start())
        deadline = time.monotonic() + 20
        while len(retained(broker, "cellctl/hall-2/+/counters", count=3)) < 3 and time.monotonic() < deadline:
            time.sleep(0.1)
        done = _cli("--broker", broker.url, "--json")
        table = _cli("--broker", broker.url)
    finally:
        for publisher in publishers:
            publisher.close()
        for book in ledgers:
            book.close()
    assert done.returncode == 0, done.stderr
    cells = [json.loads(line) for line in done.stdout.splitlines()]
    assert [(c["cell"], c["status"], c["state"]["state"], c["counters"]["defective"]) for c in cells] == [
        ("cell-1", "online", "Execute", 1), ("cell-2", "online", "Held", 2), ("cell-3", "online", "Aborted", 3)]
    assert table.returncode == 0 and "3 cell(s) on" in table.stdout
    assert all(cell in table.stdout and state in table.stdout for cell, (state, _n) in STATES.items())
    # After they closed, the broker still holds their last state and says they are offline.
    after = [json.loads(line) for line in _cli("--broker", broker.url, "--json").stdout.splitlines()]
    assert {c["cell"]: c["status"] for c in after} == {"cell-1": "offline", "cell-2": "offline", "cell-3": "offline"}


def test_an_unreachable_broker_is_one_line_and_exit_1(tmp_path):
    from .conftest import free_port

    done = _cli("--broker", f"mqtt://127.0.0.1:{free_port()}")
    assert done.returncode == 1
    assert done.stderr.strip().startswith("cellctl: error: broker mqtt://127.0.0.1:")
    assert "unreachable" in done.stderr and len(done.stderr.strip().splitlines()) == 1


def test_a_malformed_broker_url_is_one_line_and_exit_2():
    done = _cli("--broker", "tcp://broker")
    assert done.returncode == 2
    assert done.stderr.strip() == ("cellctl: error: --broker: url: broker URL must be mqtt://HOST[:PORT] or "
                                   "mqtts://HOST[:PORT] (got 'tcp://broker')")
