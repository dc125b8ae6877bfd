"""The mqtt:/opcua: sections: a malformed one is one line naming the key."""

from __future__ import annotations

import pytest

from cellctl.errors import ConfigError
from cellctl.plant.settings import OpcUaSettings, check_password, hash_password, plant_sections

GOOD = {"url": "mqtts://broker.plant", "site": "hall-2", "cell": "cell-4"}


@pytest.mark.parametrize("section, message", [
    ({"mqtt": {**GOOD, "url": "mqtt://broker:99999"}}, "mqtt.url: broker URL: Port out of range 0-65535"),
    ({"mqtt": {**GOOD, "url": "mqtt://user:pw@broker"}}, "mqtt.url: give the credentials as username/password"),
    ({"mqtt": {**GOOD, "cell": "cell/4"}}, "mqtt.cell: must be 1-64 letters"),
    ({"mqtt": {**GOOD, "cell": "#"}}, "mqtt.cell: must be 1-64 letters"),
    ({"mqtt": {**GOOD, "password": "x"}}, "mqtt: a password needs a username"),
    ({"mqtt": {**GOOD, "username": "u", "password": "x", "password_file": "/p"}}, "mqtt: give either password"),
    ({"mqtt": {**GOOD, "outbox_limit": 0}}, "mqtt.outbox_limit: Input should be greater than or equal to 10"),
    ({"mqtt": {**GOOD, "tls": {"cert_file": "c.pem"}}}, "mqtt.tls: a client certificate needs both"),
    ({"mqtt": {**GOOD, "qos": 2}}, "mqtt.qos: unknown key; allowed keys here: cell, keepalive_s,"),
    ({"mqtt": {"url": "mqtt://b", "cell": "c"}}, "mqtt.site: Field required"),
    ({"mqtt": "mqtt://b"}, "mqtt: Input should be a valid dictionary"),
    ({"opcua": {"endpoint": "http://0.0.0.0:4840"}}, "opcua.endpoint: endpoint must be opc.tcp://HOST:PORT"),
    ({"opcua": {"endpoint": "opc.tcp://0.0.0.0"}}, "opcua.endpoint: endpoint must be opc.tcp://HOST:PORT"),
    ({"opcua": {"security_policy": "Basic256Sha256_Sign"}}, "opcua: security_policy Basic256Sha256_Sign needs"),
    ({"opcua": {"users": {"olga": {"role": "admin", "password_hash": "x"}}}}, "opcua.users.olga.role: Input should be"),
    ({"opcua": {"users": {"olga": {"role": "operator", "password_hash": "plain"}}}},
     "opcua.users.olga.password_hash: password_hash must be pbkdf2_sha256$"),
    ({"opcua": {"update_period_s": 1.0}}, "opcua.update_period_s: Input should be less than or equal to 0.1"),
])
def test_a_malformed_section_is_one_line_naming_the_key(section, message):
    with pytest.raises(ConfigError) as caught:
        plant_sections({"conveyor": {}, **section}, source="cell.yaml")
    text = str(caught.value)
    assert text.startswith(f"cell.yaml: {message}"), text
    assert "\n" not in text


def test_good_sections_and_their_defaults():
    sections = plant_sections({"mqtt": GOOD, "opcua": {}}, source="cell.yaml")
    assert (sections.mqtt.port, sections.mqtt.tls_enabled, sections.mqtt.topic_root) == (8883, True, "cellctl/hall-2/cell-4")
    assert sections.opcua.host == "127.0.0.1"  # bound to the loopback unless configured
    assert plant_sections({}, source="cell.yaml").mqtt is None


def test_password_hashes_check_only_the_right_password():
    stored = hash_password("right horse", iterations=1000)
    assert check_password(stored, "right horse") and not check_password(stored, "right hors")
    assert not check_password("pbkdf2_sha256$1000$salt$not-base64!", "x")
    OpcUaSettings(users={"olga": {"role": "operator", "password_hash": stored}})


def test_an_unreadable_password_file_is_one_line(tmp_path):
    from cellctl.plant.settings import MqttSettings

    settings = MqttSettings(**GOOD, username="u", password_file=tmp_path / "missing")
    with pytest.raises(ConfigError, match=r"^mqtt.password_file: .*missing: cannot read a password \(No such file"):
        settings.read_password()


def test_config_check_names_a_bad_plant_key(tmp_path):
    import subprocess
    import sys

    from tests.cellctl.daemon.conftest import REPO

    from .conftest import cell_file

    path = cell_file(tmp_path, opcua={"endpoint": "opc.tcp://0.0.0.0"})
    done = subprocess.run([sys.executable, "-m", "cellctl", "config", "check", str(path)], capture_output=True,
                          text=True, timeout=60, cwd=REPO)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        f"cellctl: error: {path}: opcua.endpoint: endpoint must be opc.tcp://HOST:PORT[/PATH] "
        "(got 'opc.tcp://0.0.0.0')"]
    path = cell_file(tmp_path, opcua={"endpoint": "opc.tcp://0.0.0.0:4840"})
    ok = subprocess.run([sys.executable, "-m", "cellctl", "config", "check", str(path)], capture_output=True,
                        text=True, timeout=60, cwd=REPO)
    assert ok.returncode == 0, ok.stderr
