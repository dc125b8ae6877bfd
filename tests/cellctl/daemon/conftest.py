"""Fixtures that start the REAL daemon process (``cellctl daemon --dry-run``)
with a temporary socket, audit log and ledger, and a fake ``NOTIFY_SOCKET``
(a datagram socket bound in a temporary folder) that collects what the daemon
tells systemd."""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
PYTHON = sys.executable
START_TIMEOUT_S = 30.0


class NotifyListener:
    """A bound AF_UNIX datagram socket standing in for systemd; a thread
    drains it (an unread queue would fill after ten datagrams)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))
        self.sock.settimeout(0.05)
        self.messages: list[tuple[float, dict[str, str]]] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="test-notify-listener")
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except socket.timeout:
                continue
            except OSError:
                return
            fields = dict(line.split("=", 1) for line in data.decode().splitlines() if "=" in line)
            with self._lock:
                self.messages.append((time.monotonic(), fields))

    def poll(self, timeout_s: float) -> None:
        """Let ``timeout_s`` pass while the thread collects datagrams."""
        time.sleep(timeout_s)

    def snapshot(self) -> list[tuple[float, dict[str, str]]]:
        with self._lock:
            return list(self.messages)

    def wait_for(self, key: str, value: str | None = None, timeout_s: float = START_TIMEOUT_S) -> dict[str, str]:
        """The first message (old or new) with ``key`` (and ``value``)."""
        deadline = time.monotonic() + timeout_s
        while True:
            for _, fields in self.snapshot():
                if key in fields and (value is None or fields[key] == value):
                    return fields
            if time.monotonic() > deadline:
                raise AssertionError(f"no {key}={value or '*'} within {timeout_s} s; got {self.snapshot()}")
            time.sleep(0.05)

    def count(self, key: str, since: float = 0.0) -> int:
        return sum(1 for t, fields in self.snapshot() if key in fields and t >= since)

    def statuses(self) -> list[str]:
        return [fields["STATUS"] for _, fields in self.snapshot() if "STATUS" in fields]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.sock.close()


class Daemon:
    """A running ``cellctl daemon --dry-run`` and its files."""

    def __init__(self, folder: Path, socket_folder: Path, *, watchdog_usec: int = 1_000_000,
                 config: Path = REPO / "config" / "cell.sim.yaml", dry_run: bool = True,
                 extra: tuple[str, ...] = (), start_timeout_s: float = START_TIMEOUT_S,
                 env_extra: dict[str, str] | None = None) -> None:
        self.folder = folder
        self.socket_path = socket_folder / "control.sock"
        self.audit_path = folder / "audit.jsonl"
        self.ledger_path = folder / "ledger.sqlite"
        self.notify = NotifyListener(folder / "notify.sock")
        env = dict(os.environ)
        env.update(
            NOTIFY_SOCKET=str(self.notify.path),
            WATCHDOG_USEC=str(watchdog_usec),
            CELLCTL_TEST_HOOKS="1",
            PYTHONUNBUFFERED="1",
        )
        env.update(env_extra or {})
        env.pop("WATCHDOG_PID", None)
        env.pop("CELLCTL_SOCKET", None)
        self.stdout = open(folder / "daemon.log", "wb")
        self.process = subprocess.Popen(
            [PYTHON, "-m", "cellctl", "daemon", *(["--dry-run"] if dry_run else []), "--config", str(config),
             "--socket", str(self.socket_path), "--audit", str(self.audit_path),
             "--ledger", str(self.ledger_path), "--period", "0.02", *extra],
            cwd=REPO, env=env, stdout=self.stdout, stderr=subprocess.STDOUT,
        )
        try:
            self.ready = self.notify.wait_for("READY", "1", timeout_s=start_timeout_s)
        except AssertionError:
            self.stop()
            raise AssertionError(f"daemon not ready; its output:\n{self.log_text()}") from None

    def metrics_url(self) -> str:
        """The Prometheus URL the daemon logged (``--metrics-port 0`` picks a free port)."""
        for line in self.log_text().splitlines():
            if line.startswith("{") and '"metrics endpoint"' in line:
                return json.loads(line)["url"]
        raise AssertionError("the daemon logged no metrics endpoint")

    def log_text(self) -> str:
        if not self.stdout.closed:  # after a failed start the log is already closed
            self.stdout.flush()
        return (self.folder / "daemon.log").read_text(errors="replace")

    def cli(self, *args: str, user: str | None = None, timeout_s: float = 30.0,
            env_socket: str | None = None) -> subprocess.CompletedProcess:
        """``python -m cellctl ARGS --socket …``, as ``user`` via runuser when given;
        with ``env_socket`` the socket comes from $CELLCTL_SOCKET instead."""
        command = [PYTHON, "-m", "cellctl", *args]
        env = dict(os.environ)
        if env_socket is None:
            command += ["--socket", str(self.socket_path)]
        else:
            env["CELLCTL_SOCKET"] = env_socket
        if user is not None:
            command = ["runuser", "-u", user, "--", *command]
        return subprocess.run(command, cwd=REPO, capture_output=True, text=True, timeout=timeout_s, env=env)

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 20.0) -> int:
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)
        self.stdout.close()
        self.notify.close()
        return self.process.returncode


@pytest.fixture
def socket_folder():
    # World-traversable so that the test users of test_access_users can reach the socket.
    folder = Path(tempfile.mkdtemp(prefix="cellctl-sock-"))
    folder.chmod(0o755)
    yield folder
    shutil.rmtree(folder, ignore_errors=True)


@pytest.fixture
def daemon(tmp_path, socket_folder):
    running = Daemon(tmp_path, socket_folder)
    yield running
    running.stop()


@pytest.fixture(scope="module")
def shared_daemon(tmp_path_factory):
    """One daemon for a module's read-mostly tests (each starts in ~1-2 s)."""
    folder = Path(tempfile.mkdtemp(prefix="cellctl-sock-"))
    folder.chmod(0o755)
    running = Daemon(tmp_path_factory.mktemp("daemon"), folder, extra=("--metrics-port", "0"))
    yield running
    running.stop()
    shutil.rmtree(folder, ignore_errors=True)


class SimCell:
    """``cellctl sim serve`` (its own process) and a cell file for a daemon that
    reaches every simulated device over the real protocols
    (:func:`sim_backends.harness.configs.daemon_config`).  ``speed``: the plant's clock rate;
    pass ``--plant-speed`` with the same value to the daemon."""

    def __init__(self, folder: Path, *, speed: float = 1.0, seed: int = 0, **run_options) -> None:
        from sim_backends.harness.configs import daemon_config, run_config
        from sim_backends.harness.processes import SimProcess
        from sim_backends.run import RunOptions

        folder.mkdir(parents=True, exist_ok=True)
        options = RunOptions(config=REPO / "config" / "cell.sim.yaml", speed=speed, seed=seed, **run_options)
        self.speed = speed
        self.run_config = run_config(options, folder)
        self.sim = SimProcess(self.run_config, speed, folder / "sim-serve.log")
        self.urls = self.sim.urls
        self.config = daemon_config(self.run_config, self.sim.urls, folder)

    def daemon(self, folder: Path, socket_folder: Path, *, extra: tuple[str, ...] = (), **kwargs) -> Daemon:
        """The daemon hosting the whole cell on this simulator."""
        folder.mkdir(parents=True, exist_ok=True)
        return Daemon(folder, socket_folder, config=self.config, dry_run=False,
                      extra=("--plant-speed", repr(self.speed), *extra), start_timeout_s=120.0, **kwargs)

    def close(self) -> None:
        self.sim.close()


def cli_json(result) -> dict:
    """The last stdout line of a ``cellctl … --json`` run, after checking it exited 0."""
    assert result.returncode == 0, result.stderr + result.stdout
    return json.loads(result.stdout.strip().splitlines()[-1])


def account_exists(lookup, name: str) -> bool:
    """Whether ``lookup(name)`` (``pwd.getpwnam``, ``grp.getgrnam``) finds the user or group."""
    try:
        lookup(name)
    except KeyError:
        return False
    return True


def wait_for(predicate, timeout_s: float, what: str, poll_s: float = 0.5):
    """``predicate()``'s first true value, polled; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout_s} s")
        time.sleep(poll_s)


def start_production(daemon: Daemon, timeout_s: float = 30.0) -> dict:
    """``cellctl start --json``, retried while the only refusal is the air pressure.

    The simulated compressor starts with the daemon and needs about 2 s of
    plant time to pass the pressure switch (sim_backends/plant/pneumatics.py);
    on a loaded host Reset can finish sooner, and Start is then refused with
    "air pressure low" — as on the real cell, where the operator presses
    Start again.  Any other refusal fails at once."""
    deadline = time.monotonic() + timeout_s
    while True:
        result = daemon.cli("start", "--json", timeout_s=60)
        if result.returncode == 0 or "air pressure low" not in result.stderr or time.monotonic() > deadline:
            return cli_json(result)
        time.sleep(0.5)
