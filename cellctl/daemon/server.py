"""The control API: newline-delimited JSON over a Unix stream socket.

One thread accepts; each connection gets its own thread (a ``wait`` may block
for its timeout without holding up other callers), bounded by
``max_connections``.  For every connection the caller is identified from the
kernel's peer credentials (:func:`cellctl.daemon.access.identify`); a caller in
none of the cellctl groups gets one refusal line and the connection is closed.
Every request line is then validated (:func:`~cellctl.daemon.protocol.parse_request`),
checked against the caller's level, and executed on the :class:`Controller`.
A bad line gets a reply with the reason; the connection and the daemon go on.

Audit: every refused request, and every accepted request that changes or may
change the machine (all but status, items, logs, io and wait), is recorded with
its caller before the reply is sent.
"""

from __future__ import annotations

import errno
import grp
import os
import selectors
import socket
import stat
import threading
import time
from pathlib import Path
from typing import Any

from cellctl.daemon.access import GROUPS, Caller, Level, identify, required_level
from cellctl.daemon.audit import AuditLog
from cellctl.daemon.controller import Controller
from cellctl.daemon.protocol import (
    MAX_REQUEST_BYTES,
    PACKML_COMMANDS,
    RequestError,
    parse_request,
    reply_error,
    reply_ok,
)
from cellctl.errors import CellError, ConfigError, DriverError, MotionError, SupervisorError
from cellctl.logs import get_logger

log = get_logger("daemon.server")

READ_ONLY = frozenset({"status", "items", "logs", "io", "wait"})
# A connection with no request for this long is closed (frees its thread).
IDLE_TIMEOUT_S = 600.0
POLL_S = 0.2


class ControlServer:
    """Serve ``controller`` on the Unix socket at ``path``."""

    def __init__(
        self,
        path: str | Path,
        controller: Controller,
        audit: AuditLog,
        *,
        max_connections: int = 16,
        groups: dict[Level, str] | None = None,
        metrics: Any = None,
    ) -> None:
        self.path = Path(path)
        self.controller = controller
        self.audit = audit
        self.max_connections = max_connections
        self.groups = groups or GROUPS
        self.metrics = metrics
        self._stop = threading.Event()
        self._listener: socket.socket | None = None
        self._accept_thread: threading.Thread | None = None
        self._connections: dict[threading.Thread, socket.socket] = {}
        self._lock = threading.Lock()

    # -- lifecycle -----------------------------------------------------------

    def start(self) -> None:
        self._listener = _bind(self.path, self.groups[Level.VIEW])
        self._listener.listen(16)
        self._accept_thread = threading.Thread(target=self._accept_loop, name="cellctl-api-accept", daemon=True)
        self._accept_thread.start()
        log.info("control API listening", socket=str(self.path))

    def close(self) -> None:
        self._stop.set()
        if self._accept_thread is not None:
            self._accept_thread.join(timeout=5)
        with self._lock:
            connections = dict(self._connections)
        for thread, conn in connections.items():
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            thread.join(timeout=5)
        if self._listener is not None:
            self._listener.close()
            self._listener = None
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass

    def __enter__(self) -> "ControlServer":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- connections -----------------------------------------------------------

    def _accept_loop(self) -> None:
        assert self._listener is not None
        with selectors.DefaultSelector() as selector:
            selector.register(self._listener, selectors.EVENT_READ)
            while not self._stop.is_set():
                if not selector.select(POLL_S):
                    continue
                try:
                    conn, _ = self._listener.accept()
                except OSError:
                    continue
                with self._lock:
                    self._connections = {t: c for t, c in self._connections.items() if t.is_alive()}
                    busy = len(self._connections) >= self.max_connections
                if busy:
                    _send(conn, reply_error("unavailable", f"too many connections (limit {self.max_connections})"))
                    conn.close()
                    continue
                thread = threading.Thread(target=self._serve, args=(conn,), name="cellctl-api-conn", daemon=True)
                with self._lock:
                    self._connections[thread] = conn
                thread.start()

    def _serve(self, conn: socket.socket) -> None:
        try:
            with conn:
                try:
                    caller = identify(conn, self.groups)
                except OSError as err:
                    log.error("cannot read peer credentials", error=str(err))
                    return
                if not caller.may(Level.VIEW):
                    reason = (f"access denied: {caller.user} (uid {caller.uid}) is in none of the groups "
                              f"{', '.join(self.groups.values())}")
                    self.audit.record(command={"connect": str(self.path)}, outcome="refused", reason=reason,
                                      uid=caller.uid, user=caller.user, pid=caller.pid)
                    log.warning("connection refused", user=caller.user, uid=caller.uid, pid=caller.pid)
                    _send(conn, reply_error("denied", reason))
                    return
                conn.settimeout(POLL_S)
                self._read_lines(conn, caller)
        except Exception as err:  # one connection must never take the daemon down
            log.error("connection handler failed", error=repr(err))

    def _read_lines(self, conn: socket.socket, caller: Caller) -> None:
        buffer = bytearray()
        skipping = False  # inside an oversized line, dropping bytes until its newline
        last_activity = time.monotonic()
        while not self._stop.is_set():
            try:
                chunk = conn.recv(65536)
            except socket.timeout:
                if time.monotonic() - last_activity > IDLE_TIMEOUT_S:
                    return
                continue
            except OSError:
                return
            if not chunk:
                return
            last_activity = time.monotonic()
            buffer += chunk
            while True:
                newline = buffer.find(b"\n")
                if newline < 0:
                    if len(buffer) > MAX_REQUEST_BYTES:
                        if not skipping:
                            self._refuse(conn, caller, bytes(buffer[:200]), "too_large",
                                         f"request too large: over {MAX_REQUEST_BYTES} bytes without a newline")
                            skipping = True
                        buffer.clear()
                    break
                line = bytes(buffer[:newline])
                del buffer[: newline + 1]
                if skipping:
                    skipping = False
                    continue
                if line.strip():
                    if not _send(conn, self.handle_line(line, caller)):
                        return

    # -- requests ----------------------------------------------------------------

    def handle_line(self, line: bytes, caller: Caller) -> dict[str, Any]:
        """One request line from ``caller`` → its reply (never raises)."""
        try:
            request = parse_request(line)
        except RequestError as err:
            code = "too_large" if str(err).startswith("request too large") else "invalid"
            return self._refusal(line, caller, code, str(err))
        needed = required_level(request)
        command = request.model_dump()
        if not caller.may(needed):
            reason = (f"permission denied: {request.cmd} needs group {self.groups[needed]}; "
                      f"{caller.user} has {caller.level.name.lower()} rights")
            return self._refusal(command, caller, "denied", reason)
        try:
            result = self._execute(request)
        except (SupervisorError, MotionError, ConfigError) as err:
            serial = getattr(err, "serial", None)
            return self._refusal(command, caller, "refused", str(err), serial=serial)
        except CellError as err:
            if isinstance(err, DriverError) and self.metrics is not None:
                self.metrics.driver_error(err)
            return self._refusal(command, caller, "error", str(err))
        except Exception as err:
            log.error("request failed", cmd=request.cmd, error=repr(err))
            return self._refusal(command, caller, "internal", f"internal error: {type(err).__name__}: {err}")
        if request.cmd not in READ_ONLY:
            self.audit.record(command=command, outcome="accepted", serial=result.get("serial"),
                              uid=caller.uid, user=caller.user, pid=caller.pid)
            log.info("command accepted", cmd=request.cmd, serial=result.get("serial"), user=caller.user)
        if self.metrics is not None:
            self.metrics.request(request.cmd, "accepted")
        return reply_ok(**result)

    def _execute(self, request: Any) -> dict[str, Any]:
        c = self.controller
        cmd = request.cmd
        if cmd == "status":
            return {"status": c.status()}
        if cmd == "items":
            return {"items": c.items(request.limit)}
        if cmd == "logs":
            return {"logs": c.logs(request.lines)}
        if cmd == "io":
            return {"io": c.io()}
        if cmd == "wait":
            return c.wait(request.serial, request.timeout_s)
        if cmd == "estop":
            serial = c.estop()
        elif cmd in PACKML_COMMANDS:
            serial = c.command(cmd)
        elif cmd == "mode":
            serial = c.command("mode", mode=request.mode)
        elif cmd == "home":
            serial = c.home(request.joint)
        elif cmd == "jog_joint":
            serial = c.jog(joint=request.joint, step_deg=request.step_deg, speed_deg_s=request.speed_deg_s)
        elif cmd == "jog_cart":
            serial = c.jog(axis=request.axis, step=request.step, frame=request.frame)
        elif cmd == "jog_stop":
            serial = c.jog(stop=True)
        elif cmd == "force_output":
            serial = c.force_output(request.name, request.on)
        elif cmd == "resolve_item":
            serial = c.resolve_item(request.item, request.outcome, request.note)
        elif cmd == "exchange_boxes":
            serial = c.exchange_boxes(request.note)
        else:  # pragma: no cover - the union has no other members
            raise RequestError(f"unknown cmd {cmd!r}")
        return {"serial": serial, "accepted": True}

    def _refusal(self, command: Any, caller: Caller, code: str, reason: str, serial: int | None = None) -> dict:
        self.audit.record(command=command, outcome="refused", code=code, reason=reason, serial=serial,
                          uid=caller.uid, user=caller.user, pid=caller.pid)
        log.warning("request refused", code=code, reason=reason, user=caller.user)
        if self.metrics is not None:
            self.metrics.request(command.get("cmd", "?") if isinstance(command, dict) else "?", code)
        return reply_error(code, reason, **({"serial": serial} if serial else {}))

    def _refuse(self, conn: socket.socket, caller: Caller, raw: bytes, code: str, reason: str) -> None:
        _send(conn, self._refusal(raw, caller, code, reason))


def _send(conn: socket.socket, reply: dict[str, Any]) -> bool:
    import json

    data = (json.dumps(reply, separators=(",", ":"), allow_nan=False, default=str) + "\n").encode()
    try:
        conn.settimeout(5.0)
        conn.sendall(data)
        conn.settimeout(POLL_S)
    except OSError:
        return False
    return True


def _bind(path: Path, view_group: str) -> socket.socket:
    """Bind the socket file 0660, group ``view_group`` where it exists.

    The umask is set around bind() so the file never exists with looser
    rights; a stale file from a crashed daemon is replaced, a live one is not.
    """
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ConfigError(f"control socket {path}: cannot create its directory: {err.strerror}") from err
    if path.exists() or path.is_symlink():
        if not stat.S_ISSOCK(path.lstat().st_mode):
            raise ConfigError(f"control socket {path}: exists and is not a socket")
        probe = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            probe.connect(str(path))
        except OSError:
            path.unlink()  # stale: nobody listens
        else:
            raise ConfigError(f"control socket {path}: another daemon is already listening there")
        finally:
            probe.close()
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM | socket.SOCK_CLOEXEC)
    old_umask = os.umask(0o117)
    try:
        listener.bind(str(path))
    except OSError as err:
        listener.close()
        if err.errno == errno.EADDRINUSE:
            raise ConfigError(f"control socket {path}: address in use") from err
        raise ConfigError(f"control socket {path}: cannot bind: {err.strerror}") from err
    finally:
        os.umask(old_umask)
    try:
        gid = grp.getgrnam(view_group).gr_gid
    except KeyError:
        gid = None
    try:
        if gid is not None:
            os.chown(path, -1, gid)
        os.chmod(path, 0o660)
    except OSError as err:
        log.warning("cannot set the control socket's group", socket=str(path), error=str(err))
    return listener
