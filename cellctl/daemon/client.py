"""Client of the control API (used by the operator commands of ``cellctl``).

>>> ControlClient("/nonexistent/control.sock").call({"cmd": "status"})
Traceback (most recent call last):
...
cellctl.daemon.client.DaemonUnavailableError: no daemon at /nonexistent/control.sock (is cellctl.service running? --socket or CELLCTL_SOCKET pick another socket)
"""

from __future__ import annotations

import json
import os
import pwd
import socket
import struct
from pathlib import Path
from typing import Any

from cellctl.errors import CellError, InputError, SupervisorError

DEFAULT_SOCKET = "/run/cellctl/control.sock"
SOCKET_ENV = "CELLCTL_SOCKET"
#: The unit's ``User=``: a socket served by another uid (not root, not us) is not the daemon's.
DAEMON_USER = "cellctl"


class DaemonUnavailableError(CellError):
    """No daemon listens on the socket, or it went away mid-request."""

    exit_code = 3


class AccessDeniedError(CellError):
    """The daemon refused the caller (no group, or a group too low)."""

    exit_code = 4


class CommandFailedError(SupervisorError):
    """An accepted command did not complete (superseded or timed out)."""


def socket_path(option: str | Path | None) -> Path:
    """``--socket`` if given, else ``$CELLCTL_SOCKET``, else the default."""
    return Path(option or os.environ.get(SOCKET_ENV) or DEFAULT_SOCKET)


def stop_socket_path(control: str | Path) -> Path:
    """The daemon's stop socket beside its control socket (stop requests only).

    >>> str(stop_socket_path("/run/cellctl/control.sock"))
    '/run/cellctl/control-stop.sock'
    """
    control = Path(control)
    return control.with_name(f"{control.stem}-stop{control.suffix}")


def trusted_daemon_uids() -> set[int]:
    """uids that may serve the control API: root, the caller itself, the unit's user."""
    uids = {0, os.geteuid()}
    try:
        uids.add(pwd.getpwnam(DAEMON_USER).pw_uid)
    except KeyError:
        pass
    return uids


class ControlClient:
    """One connection; ``call()`` sends a request and returns the reply."""

    def __init__(self, path: str | Path, timeout_s: float = 5.0) -> None:
        self.path = Path(path)
        self.timeout_s = timeout_s
        self._sock: socket.socket | None = None
        self._reader: Any = None

    def connect(self) -> None:
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
        sock.settimeout(self.timeout_s)
        try:
            sock.connect(str(self.path))
        except (FileNotFoundError, ConnectionRefusedError) as err:
            sock.close()
            raise DaemonUnavailableError(
                f"no daemon at {self.path} (is cellctl.service running? --socket or {SOCKET_ENV} pick another socket)"
            ) from err
        except PermissionError as err:
            sock.close()
            raise AccessDeniedError(
                f"cannot open {self.path}: permission denied (the socket is for group cellctl-view)"
            ) from err
        except OSError as err:
            sock.close()
            raise DaemonUnavailableError(f"cannot connect to {self.path}: {err.strerror or err}") from err
        # The kernel's SO_PEERCRED names who listens: a socket another user swapped
        # in must not receive a command (an E-stop sent there would stop nothing).
        _, uid, _ = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED,
                                                        struct.calcsize("3i")))
        if uid not in trusted_daemon_uids():
            sock.close()
            try:
                owner = pwd.getpwuid(uid).pw_name
            except KeyError:
                owner = f"uid {uid}"
            raise AccessDeniedError(f"{self.path} is served by {owner} (uid {uid}), not by the cellctl daemon "
                                    f"(root or {DAEMON_USER}): nothing was sent")
        self._sock = sock
        self._reader = sock.makefile("rb")

    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def __enter__(self) -> "ControlClient":
        self.connect()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def request(self, request: dict[str, Any], *, timeout_s: float | None = None) -> dict[str, Any]:
        """Send ``request``, return the raw reply (``ok`` true or false)."""
        if self._sock is None:
            self.connect()
        assert self._sock is not None
        self._sock.settimeout(timeout_s or self.timeout_s)
        try:
            self._sock.sendall((json.dumps(request, separators=(",", ":")) + "\n").encode())
        except BrokenPipeError:
            pass  # the daemon may have refused us already: its reason is waiting to be read
        except OSError as err:
            raise DaemonUnavailableError(f"{self.path}: send failed: {err.strerror or err}") from err
        try:
            line = self._reader.readline()
        except socket.timeout as err:
            raise DaemonUnavailableError(f"{self.path}: no reply within {timeout_s or self.timeout_s} s") from err
        except OSError as err:
            raise DaemonUnavailableError(f"{self.path}: read failed: {err.strerror or err}") from err
        if not line:
            raise DaemonUnavailableError(f"{self.path}: the daemon closed the connection")
        try:
            reply = json.loads(line)
        except ValueError as err:
            raise DaemonUnavailableError(f"{self.path}: unreadable reply from the daemon") from err
        if not isinstance(reply, dict):
            raise DaemonUnavailableError(f"{self.path}: unreadable reply from the daemon")
        return reply

    def call(self, request: dict[str, Any], *, timeout_s: float | None = None) -> dict[str, Any]:
        """Like :meth:`request` but a refusal raises the matching CellError."""
        reply = self.request(request, timeout_s=timeout_s)
        if reply.get("ok"):
            return reply
        code, reason = reply.get("code"), str(reply.get("error", "refused"))
        if code == "denied":
            raise AccessDeniedError(reason)
        if code in ("invalid", "too_large"):
            raise InputError(reason)
        if code == "refused":
            raise SupervisorError(reason)
        if code == "unavailable":
            raise DaemonUnavailableError(reason)
        raise CellError(reason)

    def wait(self, serial: int, timeout_s: float) -> dict[str, Any]:
        """Completion of command ``serial`` (``outcome`` done, failed or timeout)."""
        return self.call({"cmd": "wait", "serial": serial, "timeout_s": timeout_s}, timeout_s=timeout_s + 5.0)
