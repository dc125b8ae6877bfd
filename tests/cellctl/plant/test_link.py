"""The daemon's plant link: outbox enabled with the broker, disabled without, sections started together."""

from __future__ import annotations

import json
import time

import pytest

from cellctl.errors import ConfigError
from cellctl.ledger.outbox import Outbox
from cellctl.plant.link import PlantLink
from cellctl.plant.settings import MqttSettings, OpcUaSettings
from cellctl.supervisor.packml import PackMLMachine

from .conftest import NEEDS_MOSQUITTO, Subscriber, retained


class Machine:
    def __init__(self) -> None:
        self.machine = PackMLMachine()

    def status(self) -> dict:
        return self.machine.snapshot()

    def command(self, name: str, **args) -> int:
        self.machine.command(name)
        return 1


@NEEDS_MOSQUITTO
def test_the_link_publishes_the_ledger_and_the_machine(broker, cell_ledger, tmp_path):
    peer = Subscriber(broker, "cellctl/+/+/events", tmp_path / "sub.txt")
    time.sleep(0.3)
    controller = Machine()
    settings = MqttSettings(url=broker.url, site="s", cell="c", status_period_s=0.1, outbox_limit=500)
    with PlantLink(settings, None, controller, cell_ledger) as link:
        assert Outbox(cell_ledger).fill().limit == 500
        cell_ledger.add_item("x")
        controller.machine.command("reset")
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and not (
                link.status()["mqtt"]["connected"] and Outbox(cell_ledger).fill().waiting == 0):
            time.sleep(0.05)
        events = peer.wait_for(lambda e: len(e) >= 1)
        state = dict(retained(broker, "cellctl/s/c/state"))
    peer.close()
    assert [(e["event"], e["item"]) for e in events] == [("recorded", "x")]
    assert json.loads(state["cellctl/s/c/state"])["state"] == "Resetting"


def test_without_a_broker_the_outbox_is_disabled(cell_ledger):
    assert Outbox(cell_ledger).fill().enabled
    with PlantLink(None, None, Machine(), cell_ledger) as link:
        assert link.status() == {"mqtt": None, "opcua": None}
    assert not Outbox(cell_ledger).fill().enabled


def test_mqtt_needs_a_ledger():
    settings = MqttSettings(url="mqtt://127.0.0.1", site="s", cell="c")
    with pytest.raises(ConfigError, match="^mqtt: the events wait in the ledger's outbox"):
        PlantLink(settings, None, Machine(), None).start()


def test_an_opcua_section_that_cannot_start_closes_the_publisher(cell_ledger, tmp_path):
    settings = MqttSettings(url="mqtt://127.0.0.1:1", site="s", cell="c")
    link = PlantLink(settings, OpcUaSettings(nodeset=tmp_path / "missing.xml"), Machine(), cell_ledger)
    with pytest.raises(ConfigError, match="^opcua.nodeset: "):
        link.start()
    assert link.publisher is None  # closed again: the leak check sees no thread left
