"""``cellctl sim up`` in a subprocess, and an operator's commands against it (tests, benches).

:class:`UpSession` starts ``python -m cellctl sim up --json`` with the options given,
waits for its JSON line, then runs ``cellctl`` commands with ``CELLCTL_SOCKET`` set to
its socket and talks to its frame server (``frames``: ``/truth``, ``/board``, …).
``close()`` stops it with SIGTERM (the daemon's controlled stop), SIGKILL after
``stop_timeout_s``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import urllib.request
from pathlib import Path
from typing import Any

#: Real seconds ``sim up`` may take to print its line (two processes start on a loaded machine).
START_TIMEOUT_S = 240.0


class UpSession:
    """One running ``cellctl sim up`` (see the module docstring)."""

    def __init__(self, state_dir: Path, *options: str, cwd: Path | None = None, log: Path | None = None) -> None:
        self.state_dir = Path(state_dir)
        self.cwd = cwd
        self.log = open(log or self.state_dir.parent / "sim-up.stderr", "wb")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "cellctl", "sim", "up", "--state-dir", str(self.state_dir), "--json", *options],
            cwd=cwd, stdout=subprocess.PIPE, stderr=self.log, stdin=subprocess.DEVNULL)
        box: dict[str, bytes] = {}
        reader = threading.Thread(target=lambda: box.setdefault("line", self.process.stdout.readline()), daemon=True)
        reader.start()
        reader.join(START_TIMEOUT_S)
        if not box.get("line"):
            self.close()
            raise RuntimeError(f"no JSON line from sim up within {START_TIMEOUT_S:g} s; see {self.log.name}")
        self.up: dict[str, Any] = json.loads(box["line"])
        self.env = {**os.environ, "CELLCTL_SOCKET": self.up["socket"]}

    def cli(self, *args: str, timeout_s: float = 900.0) -> subprocess.CompletedProcess:
        """``cellctl ARGS`` against this cell (stdin closed: no prompt waits)."""
        return subprocess.run([sys.executable, "-m", "cellctl", *args], cwd=self.cwd, env=self.env,
                              capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)

    def ok(self, *args: str, timeout_s: float = 900.0) -> str:
        """``cellctl ARGS``; RuntimeError with its output unless it exits 0; returns stdout."""
        result = self.cli(*args, timeout_s=timeout_s)
        if result.returncode != 0:
            raise RuntimeError(f"cellctl {' '.join(args)}: rc {result.returncode}\n{result.stdout}{result.stderr}")
        return result.stdout

    def frames(self, path: str, body: dict | None = None, method: str | None = None) -> Any:
        """A JSON request to the frame server (GET, or POST with ``body``)."""
        request = urllib.request.Request(self.up["cameras"] + path, method=method or ("GET" if body is None else "POST"),
                                         data=None if body is None else json.dumps(body).encode(),
                                         headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=30.0) as reply:
            return json.loads(reply.read())

    def close(self, stop_timeout_s: float = 90.0) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(stop_timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(30.0)
        if self.process.stdout is not None:
            self.process.stdout.close()
        self.log.close()

    def __enter__(self) -> "UpSession":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
