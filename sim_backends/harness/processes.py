"""The simulator and the daemon in their own processes (no GIL shared with the harness)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

from cellctl.errors import CellError, SupervisorError


class SimProcess:
    """``cellctl sim serve`` in a subprocess; ``urls`` from its JSON line."""

    def __init__(self, config_path: Path, speed: float, log_path: Path, timeout_s: float = 120.0) -> None:
        self._log = open(log_path, "wb")
        command = [sys.executable, "-m", "cellctl", "sim", "serve", "--config", str(config_path), "--speed", repr(speed)]
        self.process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=self._log, stdin=subprocess.DEVNULL,
                                        preexec_fn=die_with_parent)
        self.urls: dict[str, Any] = {}
        try:
            self.urls = self._read_line(timeout_s)
        except BaseException:
            self.close()
            raise

    def _read_line(self, timeout_s: float) -> dict[str, Any]:
        box: dict[str, Any] = {}

        def read() -> None:
            box["line"] = self.process.stdout.readline()

        reader = threading.Thread(target=read, name="cellctl-sim-run-serve-line", daemon=True)
        reader.start()
        reader.join(timeout_s)
        line = box.get("line", b"")
        if not line:
            code = self.process.poll()
            raise SupervisorError(f"`cellctl sim serve` gave no URLs within {timeout_s:g} s"
                                  + (f" (exit code {code}; see {self._log.name})" if code is not None else ""))
        try:
            urls = json.loads(line)
        except ValueError as err:
            raise SupervisorError(f"`cellctl sim serve` printed {line[:200]!r}, not its JSON line") from err
        if urls.get("missing"):
            raise SupervisorError(f"simulated services missing: {', '.join(urls['missing'])}")
        return urls

    def get(self, path: str, timeout_s: float = 5.0) -> Any:
        with urllib.request.urlopen(self.urls["cameras"] + path, timeout=timeout_s) as reply:
            return json.loads(reply.read())

    def post(self, path: str, body: dict[str, Any], timeout_s: float = 5.0) -> Any:
        request = urllib.request.Request(self.urls["cameras"] + path, data=json.dumps(body).encode(),
                                         headers={"Content-Type": "application/json"}, method="POST")
        with urllib.request.urlopen(request, timeout=timeout_s) as reply:
            return json.loads(reply.read())

    def delete(self, path: str, timeout_s: float = 5.0) -> Any:
        request = urllib.request.Request(self.urls["cameras"] + path, method="DELETE")
        with urllib.request.urlopen(request, timeout=timeout_s) as reply:
            return json.loads(reply.read())

    def truth(self) -> dict[str, Any]:
        return self.get("/truth")

    def close(self) -> None:
        process = self.process
        if process.poll() is None:
            process.send_signal(signal.SIGTERM)
            try:
                process.wait(15.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(5.0)
        if process.stdout is not None:
            process.stdout.close()
        self._log.close()


def die_with_parent() -> None:
    """In the child: SIGTERM when the parent dies (Linux prctl PR_SET_PDEATHSIG),
    so a killed run never leaves a simulator behind."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)
    except (OSError, AttributeError):
        pass


class DaemonProcess:
    """``cellctl daemon`` on the soak's config; ready when its socket answers ``status``."""

    def __init__(self, config_path: Path, folder: Path, ledger: Path, speed: float, number: int,
                 timeout_s: float = 120.0) -> None:
        from cellctl.daemon.client import ControlClient

        self.socket = folder / "control.sock"
        self.log_path = folder / f"daemon-{number:03d}.log"
        self._log = open(self.log_path, "wb")
        env = {k: v for k, v in os.environ.items() if k not in ("NOTIFY_SOCKET", "WATCHDOG_USEC", "WATCHDOG_PID",
                                                                   "CELLCTL_SOCKET", "CELLCTL_TEST_HOOKS")}
        env["PYTHONUNBUFFERED"] = "1"
        command = [sys.executable, "-m", "cellctl", "daemon", "--config", str(config_path),
                   "--socket", str(self.socket), "--audit", str(folder / "audit.jsonl"),
                   "--ledger", str(ledger), "--plant-speed", repr(float(speed))]
        self.process = subprocess.Popen(command, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                        env=env, preexec_fn=die_with_parent)
        self.client = ControlClient(self.socket, timeout_s=10.0)
        try:
            self._wait_ready(timeout_s)
        except BaseException:
            self.kill()
            raise

    def _wait_ready(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            code = self.process.poll()
            if code is not None:
                raise SupervisorError(f"the daemon exited with code {code} during start-up; see {self.log_path}")
            try:
                self.status()
                return
            except CellError:
                if time.monotonic() > deadline:
                    raise SupervisorError(f"the daemon did not answer within {timeout_s:g} s; see {self.log_path}")
                time.sleep(0.2)

    def alive(self) -> bool:
        return self.process.poll() is None

    def call(self, request: dict[str, Any], timeout_s: float = 10.0) -> dict[str, Any]:
        try:
            return self.client.call(request, timeout_s=timeout_s)
        except CellError:
            self.client.close()  # a fresh connection next time
            raise

    def status(self) -> dict[str, Any]:
        return self.call({"cmd": "status"})["status"]

    def command(self, command_name: str, wait_s: float = 0.0, **fields: Any) -> dict[str, Any]:
        """A command; with ``wait_s`` its completion (``outcome`` done/failed/timeout)."""
        reply = self.call({"cmd": command_name, **fields})
        serial = reply.get("serial")
        if wait_s and serial:
            return self.call({"cmd": "wait", "serial": int(serial), "timeout_s": float(wait_s)}, timeout_s=wait_s + 5)
        return reply

    def kill(self) -> None:
        """SIGKILL, as a crash would."""
        self.client.close()
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGKILL)
        self.process.wait(10.0)
        self._log.close()

    def terminate(self, timeout_s: float = 30.0) -> int:
        """SIGTERM: the daemon's controlled stop."""
        self.client.close()
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5.0)
        self._log.close()
        return self.process.returncode
