"""A real Mosquitto (Debian's) on 127.0.0.1 with a test-owned configuration,
and ``mosquitto_sub`` as the independent peer that reads what the cell sent."""

from __future__ import annotations

import json
import os
import pwd
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

from cellctl.ledger import Ledger
from cellctl.ledger.outbox import Outbox

NEEDS_MOSQUITTO = pytest.mark.skipif(
    not (shutil.which("mosquitto") and shutil.which("mosquitto_sub") and shutil.which("mosquitto_passwd")),
    reason="needs Debian's mosquitto and mosquitto-clients (.ci/run installs them as root)")


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Mosquitto:
    """One broker process; :meth:`stop` and :meth:`start` again keep its port,
    its persistence file (retained messages, queued QoS 1 messages) and its users."""

    def __init__(self, folder: Path, *, users: dict[str, str] | None = None, tls: "Certificates | None" = None) -> None:
        self.folder = folder
        self.port = free_port()
        self.url = f"{'mqtts' if tls else 'mqtt'}://127.0.0.1:{self.port}"
        self.process: subprocess.Popen | None = None
        # As root mosquitto would switch to the user "mosquitto", who cannot read the test's folder.
        lines = [f"user {pwd.getpwuid(os.getuid()).pw_name}", f"listener {self.port} 127.0.0.1", "persistence true", f"persistence_location {folder}/",
                 f"log_dest file {folder}/mosquitto.log", "log_type all"]
        if tls is not None:
            lines += [f"cafile {tls.ca}", f"certfile {tls.cert}", f"keyfile {tls.key}"]
        if users:
            passwords = folder / "passwords"
            passwords.touch()
            for user, password in users.items():
                subprocess.run(["mosquitto_passwd", "-b", str(passwords), user, password], check=True,
                               capture_output=True, timeout=10)
            lines += ["allow_anonymous false", f"password_file {passwords}"]
        else:
            lines += ["allow_anonymous true"]
        self.config = folder / "mosquitto.conf"
        self.config.write_text("\n".join(lines) + "\n")

    def start(self) -> "Mosquitto":
        self.process = subprocess.Popen(["mosquitto", "-c", str(self.config)], stdout=subprocess.DEVNULL,
                                        stderr=subprocess.PIPE)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"mosquitto exited: {self.process.stderr.read().decode()[-400:]}")
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.2).close()
                return self
            except OSError:
                time.sleep(0.02)
        raise RuntimeError("mosquitto did not listen within 10 s")

    def stop(self) -> None:
        if self.process is not None:
            self.process.terminate()
            self.process.wait(timeout=10)
            self.process.stderr.close()
            self.process = None


class Certificates:
    """A throw-away CA and a server certificate for 127.0.0.1 signed by it (openssl)."""

    def __init__(self, folder: Path, name: str = "ca") -> None:
        self.ca, self.cert, self.key = folder / f"{name}.pem", folder / "server.pem", folder / "server.key"
        ca_key, csr = folder / f"{name}.key", folder / "server.csr"
        san = folder / "san.ext"
        san.write_text("subjectAltName=IP:127.0.0.1\n")
        for command in (
            ["req", "-x509", "-newkey", "rsa:2048", "-nodes", "-days", "2", "-subj", f"/CN=test {name}",
             "-keyout", str(ca_key), "-out", str(self.ca)],
            ["req", "-newkey", "rsa:2048", "-nodes", "-subj", "/CN=127.0.0.1", "-keyout", str(self.key),
             "-out", str(csr)],
            ["x509", "-req", "-in", str(csr), "-CA", str(self.ca), "-CAkey", str(ca_key), "-CAcreateserial",
             "-days", "2", "-extfile", str(san), "-out", str(self.cert)],
        ):
            subprocess.run(["openssl", *command], check=True, capture_output=True, timeout=60)


@pytest.fixture
def broker(tmp_path):
    folder = tmp_path / "broker"
    folder.mkdir()
    mosquitto = Mosquitto(folder).start()
    yield mosquitto
    mosquitto.stop()


class Subscriber:
    """``mosquitto_sub`` with a persistent session (``-c``, QoS 1): what the broker
    holds for it while it or the broker was away reaches it after it reconnected."""

    def __init__(self, broker: Mosquitto, topic: str, out: Path, *, client_id: str = "test-peer") -> None:
        self.out = out
        self._handle = open(out, "ab")
        self.process = subprocess.Popen(
            ["mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker.port), "-t", topic, "-q", "1", "-c",
             "-i", client_id, "-v"], stdout=self._handle, stderr=subprocess.DEVNULL)

    def lines(self) -> list[tuple[str, str]]:
        text = self.out.read_text(encoding="utf-8") if self.out.exists() else ""
        return [tuple(line.split(" ", 1)) for line in text.splitlines() if " " in line]  # type: ignore[misc]

    def events(self) -> list[dict]:
        return [json.loads(payload) for _topic, payload in self.lines()]

    def wait_for(self, predicate, timeout_s: float = 20.0) -> list[dict]:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            events = self.events()
            if predicate(events):
                return events
            time.sleep(0.05)
        return self.events()

    def close(self) -> None:
        self.process.terminate()
        self.process.wait(timeout=10)
        self._handle.close()


def retained(broker: Mosquitto, topic: str, *, count: int = 1) -> list[tuple[str, str]]:
    """The retained messages of ``topic`` (a filter), read by ``mosquitto_sub``."""
    done = subprocess.run(["mosquitto_sub", "-h", "127.0.0.1", "-p", str(broker.port), "-t", topic, "-v",
                           "-C", str(count), "-W", "5", "--retained-only"],
                          capture_output=True, text=True, timeout=15)
    return [tuple(line.split(" ", 1)) for line in done.stdout.splitlines() if " " in line]  # type: ignore[misc]


@pytest.fixture
def cell_ledger(tmp_path):
    book = Ledger.open(tmp_path / "ledger.sqlite3")
    Outbox(book).enable(limit=10_000)
    yield book
    book.close()


def cell_file(folder: Path, **sections) -> Path:
    """config/cell.sim.yaml with its files named absolutely and ``sections`` added, as FOLDER/cell.yaml."""
    import yaml

    repo = Path(__file__).resolve().parents[3]
    data = yaml.safe_load((repo / "config" / "cell.sim.yaml").read_text())
    data["cameras"]["calibration"] = str(repo / "config" / "cameras.yaml")
    data["arm_file"] = str(repo / "config" / "arm.yaml")
    data.update(sections)
    path = folder / "cell.yaml"
    path.write_text(yaml.safe_dump(data))
    return path
