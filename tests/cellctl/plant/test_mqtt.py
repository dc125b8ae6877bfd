"""The MQTT link against a real Mosquitto, read back by ``mosquitto_sub``."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cellctl.ledger.outbox import Outbox
from cellctl.plant.mqtt import Publisher
from cellctl.plant.settings import MqttSettings
from cellctl.plant.tags import cell_tags

from .conftest import NEEDS_MOSQUITTO, Mosquitto, Subscriber, retained

pytestmark = NEEDS_MOSQUITTO
REPO = Path(__file__).resolve().parents[3]


def _settings(broker: Mosquitto, **more) -> MqttSettings:
    return MqttSettings(url=broker.url, site="hall-2", cell="cell-4", status_period_s=0.1, **more)


def _wait(predicate, timeout_s: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


def _place(book, item: str, box: str) -> None:
    """The ledger calls of one item's cycle, up to placed in ``box``."""
    book.add_item(item)
    for step in ("model", "index", "recognize", "pick", "place"):
        book.begin_step(item, step, box=box if step == "place" else None)
        if step == "model":
            book.record_model(item, photo_path="p.png", model_path="m.npz", photo_sha256="a" * 64,
                              model_sha256="b" * 64)
        if step == "recognize":
            book.record_recognition(item, x_mm=0, y_mm=0, z_mm=680, theta_deg=0, fitness=0.9, found=True)
        book.end_step(item, step, ok=True)


def test_events_reach_an_independent_subscriber_and_leave_the_outbox(broker, cell_ledger, tmp_path):
    peer = Subscriber(broker, "cellctl/+/+/events", tmp_path / "sub.txt")
    time.sleep(0.3)
    outbox = Outbox(cell_ledger)
    with Publisher(_settings(broker), outbox) as publisher:
        for n in range(3):
            _place(cell_ledger, f"shirt-{n}", f"B-{n + 1}")
        events = peer.wait_for(lambda e: len(e) >= 6)
        assert _wait(lambda: outbox.fill().waiting == 0)
        assert publisher.status["connected"] and publisher.status["message"] == ""
    peer.close()
    assert [(e["event"], e["item"]) for e in events] == [
        (kind, f"shirt-{n}") for n in range(3) for kind in ("recorded", "placed")]
    placed = [e for e in events if e["event"] == "placed"]
    assert [(e["box"], e["box_set"]) for e in placed] == [("B-1", 1), ("B-2", 1), ("B-3", 1)]
    assert all(e["site"] == "hall-2" and e["cell"] == "cell-4" and e["schema"] == 1 for e in events)
    assert len({e["id"] for e in events}) == 6
    topics = {topic for topic, _ in peer.lines()}
    assert topics == {"cellctl/hall-2/cell-4/events"}


def test_a_broker_away_for_a_while_loses_nothing_and_keeps_the_order(broker, cell_ledger, tmp_path):
    peer = Subscriber(broker, "cellctl/+/+/events", tmp_path / "sub.txt")
    time.sleep(0.3)
    outbox = Outbox(cell_ledger)
    with Publisher(_settings(broker), outbox, reconnect_max_s=1) as publisher:
        for n in range(5):
            _place(cell_ledger, f"a-{n}", "B-1")
        assert _wait(lambda: outbox.fill().waiting == 0)
        broker.stop()
        for n in range(5):  # the cell goes on while the broker is away
            _place(cell_ledger, f"b-{n}", "B-2")
        assert _wait(lambda: not publisher.status["connected"])
        time.sleep(1.5)
        away = publisher.status
        assert away["outbox_waiting"] == 10 and "events wait in the outbox" in away["message"]
        broker.start()
        assert _wait(lambda: outbox.fill().waiting == 0, timeout_s=30)
        events = peer.wait_for(lambda e: len({x["id"] for x in e}) >= 20)
    peer.close()
    unique = list({e["id"]: e for e in events}.values())  # at least once: drop repeats by id
    assert [(e["event"], e["item"]) for e in unique] == [
        (kind, f"{prefix}-{n}") for prefix in "ab" for n in range(5) for kind in ("recorded", "placed")]
    assert [e["seq"] for e in unique] == sorted(e["seq"] for e in unique)


def test_the_retained_state_counters_and_attention_describe_the_cell(broker, cell_ledger):
    status = {"state": "Execute", "state_current": 6, "unit_mode": "Production", "unit_mode_current": 1,
              "attention": [{"what": "air pressure low", "do": "open the main valve"}]}
    _place(cell_ledger, "x", "B-1")
    cell_ledger.add_item("y")
    cell_ledger.reject("y", "torn")
    source = lambda: cell_tags(status, cell_ledger.item_counts())  # noqa: E731
    with Publisher(_settings(broker), Outbox(cell_ledger), tags=source):
        assert _wait(lambda: len(retained(broker, "cellctl/hall-2/cell-4/+", count=4)) == 4)
    got = dict(retained(broker, "cellctl/hall-2/cell-4/+", count=4))
    assert got["cellctl/hall-2/cell-4/status"] == "offline"  # said at close
    state = json.loads(got["cellctl/hall-2/cell-4/state"])
    counters = json.loads(got["cellctl/hall-2/cell-4/counters"])
    attention = json.loads(got["cellctl/hall-2/cell-4/attention"])
    assert (state["state"], state["state_current"], state["unit_mode"]) == ("Execute", 6, "Production")
    assert (counters["processed"], counters["defective"], counters["placed"]) == (2, 1, 1)
    assert attention["count"] == 1 and attention["items"][0]["what"] == "air pressure low"


def test_the_last_will_says_offline_when_the_link_dies(broker, cell_ledger):
    publisher = Publisher(_settings(broker, keepalive_s=5), Outbox(cell_ledger)).start()
    assert _wait(lambda: publisher.status["connected"])
    assert retained(broker, "cellctl/hall-2/cell-4/status") == [("cellctl/hall-2/cell-4/status", "online")]
    # Cut the TCP link without a DISCONNECT: the broker sends the will.
    publisher._client.socket().close()
    assert _wait(lambda: retained(broker, "cellctl/hall-2/cell-4/status") ==
                 [("cellctl/hall-2/cell-4/status", "offline")], timeout_s=15)
    publisher.close()


@pytest.fixture
def secured(tmp_path):
    folder = tmp_path / "secured"
    folder.mkdir()
    mosquitto = Mosquitto(folder, users={"cell-4": "right horse battery"}).start()
    yield mosquitto
    mosquitto.stop()


def test_wrong_credentials_are_a_status_message_and_nothing_is_dropped(secured, cell_ledger):
    cell_ledger.add_item("kept")
    outbox = Outbox(cell_ledger)
    with Publisher(_settings(secured, username="cell-4", password="wrong"), outbox) as publisher:
        assert _wait(lambda: "refused the connection" in publisher.status["message"])
        status = publisher.status
        assert not status["connected"] and "check mqtt.username" in status["message"]
        cell_ledger.add_item("still recorded")
    assert [e.item_id for e in outbox.pending()] == ["kept", "still recorded"]


def test_right_credentials_from_a_password_file(secured, cell_ledger, tmp_path):
    secret = tmp_path / "mqtt.password"
    secret.write_text("right horse battery\n")
    outbox = Outbox(cell_ledger)
    cell_ledger.add_item("sent")
    with Publisher(_settings(secured, username="cell-4", password_file=secret), outbox) as publisher:
        assert _wait(lambda: outbox.fill().waiting == 0)
        assert publisher.acknowledged == 1


def test_an_unreachable_broker_is_a_status_message(cell_ledger):
    from .conftest import free_port

    settings = MqttSettings(url=f"mqtt://127.0.0.1:{free_port()}", site="s", cell="c")
    with Publisher(settings, Outbox(cell_ledger)) as publisher:
        assert _wait(lambda: "unreachable" in publisher.status["message"], timeout_s=10)
        assert not publisher.status["connected"]


# A cell that records items and publishes them until it is killed.
CHILD = r"""
import sys
from cellctl.ledger import Ledger
from cellctl.ledger.outbox import Outbox
from cellctl.plant.mqtt import Publisher
from cellctl.plant.settings import MqttSettings
book = Ledger.open(sys.argv[1])
outbox = Outbox(book)
outbox.enable(limit=10_000)
Publisher(MqttSettings(url=sys.argv[2], site="s", cell="c"), outbox).start()
n = 0
while True:
    book.add_item(f"item-{n:04d}")
    book.reject(f"item-{n:04d}", "test")
    print(n, flush=True)
    n += 1
"""


def test_sigkill_while_publishing_loses_nothing_after_restart(broker, tmp_path):
    path = tmp_path / "ledger.sqlite3"
    peer = Subscriber(broker, "cellctl/+/+/events", tmp_path / "sub.txt")
    time.sleep(0.3)
    child = subprocess.Popen([sys.executable, "-c", CHILD, str(path), broker.url], cwd=REPO,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in child.stdout:
            if int(line) >= 40:
                break
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait(timeout=10)
        child.stdout.close()
        child.stderr.close()
    from cellctl.ledger import Ledger

    with Ledger.open(path) as book:
        # The kill may fall between an item's arrival and its reject: expect what the ledger holds.
        expected = [(kind, r.item_id) for r in book.items()
                    for kind in (("recorded", "rejected") if r.state.value == "rejected" else ("recorded",))]
        outbox = Outbox(book)
        with Publisher(MqttSettings(url=broker.url, site="s", cell="c"), outbox):
            assert _wait(lambda: outbox.fill().waiting == 0)
            events = peer.wait_for(lambda e: len({x["id"] for x in e}) >= len(expected))
    peer.close()
    assert len(expected) >= 82
    unique = list({e["id"]: e for e in events}.values())
    assert [(e["event"], e["item"]) for e in unique] == expected
    assert [e["seq"] for e in unique] == list(range(1, len(expected) + 1))


def test_a_status_that_cannot_be_read_is_said_and_then_forgotten(broker, cell_ledger):
    failing = {"now": True}

    def tags():
        if failing["now"]:
            raise RuntimeError("cell status unreadable")
        return cell_tags({"state": "Idle", "state_current": 4}, {})

    with Publisher(_settings(broker), Outbox(cell_ledger), tags=tags) as publisher:
        assert _wait(lambda: "cell status unreadable" in publisher.status["message"])
        failing["now"] = False
        assert _wait(lambda: publisher.status["message"] == "")
        cell_ledger.add_item("still sent")
        assert _wait(lambda: Outbox(cell_ledger).fill().waiting == 0)


@pytest.mark.skipif(not shutil.which("openssl"), reason="needs openssl for the test certificates")
def test_tls_to_a_broker_signed_by_the_configured_ca_and_a_wrong_ca_said(cell_ledger, tmp_path):
    from .conftest import Certificates

    folder = tmp_path / "tls"
    folder.mkdir()
    certificates = Certificates(folder)
    stranger = Certificates(tmp_path, name="other-ca")  # a CA that did not sign the broker
    secured = Mosquitto(folder, tls=certificates).start()
    try:
        outbox = Outbox(cell_ledger)
        cell_ledger.add_item("over tls")
        with Publisher(_settings(secured, tls={"ca_file": stranger.ca}), outbox) as publisher:
            assert _wait(lambda: "TLS certificate not trusted" in publisher.status["message"], timeout_s=10)
            assert outbox.fill().waiting == 1
        with Publisher(_settings(secured, tls={"ca_file": certificates.ca}), outbox) as publisher:
            assert _wait(lambda: outbox.fill().waiting == 0)
            assert publisher.status["connected"] and secured.url.startswith("mqtts://")
    finally:
        secured.stop()
