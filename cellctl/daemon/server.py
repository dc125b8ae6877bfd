"""The control API: newline-delimited JSON over Unix stream sockets.

Two sockets, both mode 0660 group ``cellctl-view``
(:func:`cellctl.daemon.socketfile.bind_unix_socket`, which refuses a
directory another user controls):

- the **control socket** (``control.sock``) takes every request;
- the **stop socket** beside it (:func:`~cellctl.daemon.client.stop_socket_path`,
  ``control-stop.sock``) takes only :data:`STOP_SOCKET_COMMANDS` -- stopping
  has a path of its own that requests of any other kind cannot fill.

One thread accepts on both; each admitted connection gets its own thread (a
``wait`` may block for its timeout without holding up other callers).  The
caller is identified at ``accept()`` from the kernel's peer credentials
(:func:`cellctl.daemon.access.identify`), and admitted only within its limits,
so that no user -- least of all one in the view group -- can take the slots
another user needs:

- at most :data:`CONNECTIONS_PER_USER` live connections per uid on the control
  socket, by the caller's level (root: :data:`ROOT_CONNECTIONS`), and
  :data:`STOP_CONNECTIONS_PER_USER` on the stop socket; in all at most
  ``max_connections`` and :data:`MAX_STOP_CONNECTIONS`;
- a connection that has sent no whole request line within
  :data:`FIRST_REQUEST_TIMEOUT_S` is closed; one idle for :data:`IDLE_TIMEOUT_S`
  (:data:`STOP_IDLE_TIMEOUT_S` on the stop socket) too.

A caller in none of the cellctl groups gets one refusal line and the
connection is closed.  Every request line is then validated
(:func:`~cellctl.daemon.protocol.parse_request`), checked against the caller's
level, and executed on the :class:`Controller`.  A bad line gets a reply with
the reason; the connection and the daemon go on.

Audit: every refused request (rate-limited per user, :mod:`cellctl.daemon.audit`),
and every request that changes or may change the machine (all but status,
items, item, events, picture, logs, io and wait), is recorded with its caller -- the latter twice:
``requested`` *before* it is executed and ``accepted`` (with its serial) or
``refused`` after.  A request ``on_behalf_of`` a user (from the operator panel's
group only, :data:`~cellctl.daemon.access.HMI_GROUP`) is checked and recorded as
that user, ``"USER via hmi"``; a ``login`` request records a panel login.  When that first record cannot be written, or the storage
guard (:mod:`cellctl.daemon.storage`) has tripped, the command is refused
(stopping excepted: it is executed and logged to the journal).
"""

from __future__ import annotations

import json
import selectors
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cellctl.daemon.access import (
    GROUPS,
    HMI_GROUP,
    Caller,
    Level,
    identify,
    may_act_for_others,
    required_level,
    user_caller,
)
from cellctl.daemon.audit import AuditLog, AuditWriteError
from cellctl.daemon.client import stop_socket_path
from cellctl.daemon.controller import Controller
from cellctl.daemon.protocol import (
    MAX_REQUEST_BYTES,
    PACKML_COMMANDS,
    RequestError,
    parse_request,
    reply_error,
    reply_ok,
)
from cellctl.daemon.socketfile import bind_unix_socket
from cellctl.errors import CONFIG_ERRORS, INPUT_ERRORS, KNOWN_ERRORS, MOTION_ERRORS, REFUSAL_ERRORS, DriverError
from cellctl.logs import get_logger

log = get_logger("daemon.server")

READ_ONLY = frozenset({"status", "items", "item", "events", "picture", "logs", "io", "wait"})
#: Stopping: never refused for lack of resources or of a record.
STOP_COMMANDS = frozenset({"estop", "stop", "abort", "jog_stop"})
STOP_SOCKET_COMMANDS = STOP_COMMANDS | {"wait"}
MAX_CONNECTIONS = 64
MAX_STOP_CONNECTIONS = 32
#: Live control-socket connections one uid may hold, by its level.
CONNECTIONS_PER_USER = {Level.NONE: 1, Level.VIEW: 4, Level.OPERATOR: 8, Level.MAINT: 8}
ROOT_CONNECTIONS = 16
STOP_CONNECTIONS_PER_USER = 2
#: A connection with no whole request line this long after connect() is closed.
FIRST_REQUEST_TIMEOUT_S = 5.0
#: A connection with no request for this long is closed (frees its thread).
IDLE_TIMEOUT_S = 600.0
STOP_IDLE_TIMEOUT_S = 10.0
LISTEN_BACKLOG = 128
POLL_S = 0.2


@dataclass(frozen=True)
class _Kind:
    """One listening socket and its rules."""

    name: str
    allowed: frozenset[str] | None  # None: every command
    per_user: int | None  # None: by level (CONNECTIONS_PER_USER)
    limit: int
    idle_s: float


class ControlServer:
    """Serve ``controller`` on the Unix sockets at ``path`` and beside it."""

    def __init__(
        self,
        path: str | Path,
        controller: Controller,
        audit: AuditLog,
        *,
        max_connections: int = MAX_CONNECTIONS,
        groups: dict[Level, str] | None = None,
        metrics: Any = None,
        storage: Any = None,
    ) -> None:
        self.path = Path(path)
        self.stop_path = stop_socket_path(self.path)
        self.controller = controller
        self.audit = audit
        self.max_connections = max_connections
        self.groups = groups or GROUPS
        self.metrics = metrics
        #: :class:`cellctl.daemon.storage.StorageGuard` (``problem()``, ``status()``, ``attention()``), or None.
        self.storage = storage
        self._control = _Kind("control", None, None, max_connections, IDLE_TIMEOUT_S)
        self._stopkind = _Kind("stop", STOP_SOCKET_COMMANDS, STOP_CONNECTIONS_PER_USER, MAX_STOP_CONNECTIONS,
                               STOP_IDLE_TIMEOUT_S)
        self._stop = threading.Event()
        self._listeners: dict[socket.socket, tuple[_Kind, Path]] = {}
        self._accept_thread: threading.Thread | None = None
        self._connections: dict[socket.socket, tuple[threading.Thread, _Kind, int]] = {}
        self._lock = threading.Lock()

    # -- lifecycle -----------------------------------------------------------

    def start(self) -> None:
        view_group = self.groups[Level.VIEW]
        control = bind_unix_socket(self.path, view_group, backlog=LISTEN_BACKLOG)
        try:
            stop = bind_unix_socket(self.stop_path, view_group, backlog=LISTEN_BACKLOG)
        except BaseException:
            control.close()
            self.path.unlink(missing_ok=True)
            raise
        self._listeners = {control: (self._control, self.path), stop: (self._stopkind, self.stop_path)}
        self._accept_thread = threading.Thread(target=self._accept_loop, name="cellctl-api-accept", daemon=True)
        self._accept_thread.start()
        log.info("control API listening", socket=str(self.path), stop_socket=str(self.stop_path))

    def close(self) -> None:
        self._stop.set()
        if self._accept_thread is not None:
            self._accept_thread.join(timeout=5)
        with self._lock:
            connections = dict(self._connections)
        for conn, (thread, _, _) in connections.items():
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            thread.join(timeout=5)
        for listener, (_, path) in self._listeners.items():
            listener.close()
            try:
                path.unlink()
            except FileNotFoundError:
                pass
        self._listeners = {}

    def __enter__(self) -> "ControlServer":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- connections -----------------------------------------------------------

    def _accept_loop(self) -> None:
        with selectors.DefaultSelector() as selector:
            for listener in self._listeners:
                selector.register(listener, selectors.EVENT_READ)
            while not self._stop.is_set():
                ready = selector.select(POLL_S)
                for key, _ in ready:
                    self._accept(key.fileobj)  # type: ignore[arg-type]
                try:
                    self.audit.flush_due()
                except AuditWriteError:
                    pass  # reported to the storage guard by the audit log

    def _accept(self, listener: socket.socket) -> None:
        kind, path = self._listeners[listener]
        try:
            conn, _ = listener.accept()
        except OSError:
            return
        conn.settimeout(1.0)  # a refusal line to a peer that does not read must not hold up accept()
        try:
            caller = identify(conn, self.groups)
        except OSError as err:
            log.error("cannot read peer credentials", error=str(err))
            conn.close()
            return
        if not caller.may(Level.VIEW):
            reason = (f"access denied: {caller.user} (uid {caller.uid}) is in none of the groups "
                      f"{', '.join(self.groups.values())}")
            self._audit_refusal({"connect": str(path)}, caller, "denied", reason)
            log.warning("connection refused", user=caller.user, uid=caller.uid, pid=caller.pid)
            _send(conn, reply_error("denied", reason))
            conn.close()
            return
        busy = self._admit(kind, caller)
        if busy:
            self._audit_refusal({"connect": str(path)}, caller, "unavailable", busy)
            _send(conn, reply_error("unavailable", busy))
            conn.close()
            return
        thread = threading.Thread(target=self._serve, args=(conn, caller, kind), name=f"cellctl-api-{kind.name}",
                                  daemon=True)
        with self._lock:
            self._connections[conn] = (thread, kind, caller.uid)
        thread.start()

    def _admit(self, kind: _Kind, caller: Caller) -> str:
        """"" when ``caller`` may have one more connection of ``kind``, else why not."""
        if kind.per_user is not None:
            per_user = kind.per_user
        else:
            per_user = ROOT_CONNECTIONS if caller.is_root else CONNECTIONS_PER_USER[caller.level]
        where = "" if kind is self._control else f" on the stop socket {self.stop_path}"
        with self._lock:
            live = [uid for _, k, uid in self._connections.values() if k is kind]
        if live.count(caller.uid) >= per_user:
            return (f"too many connections from {caller.user}{where} "
                    f"(limit {per_user} for {'root' if caller.is_root else caller.level.name.lower()})")
        if len(live) >= kind.limit:
            return f"too many connections{where} (limit {kind.limit})"
        return ""

    def _serve(self, conn: socket.socket, caller: Caller, kind: _Kind) -> None:
        try:
            with conn:
                conn.settimeout(POLL_S)
                self._read_lines(conn, caller, kind)
        except Exception as err:  # one connection must never take the daemon down
            log.error("connection handler failed", error=repr(err))
        finally:
            with self._lock:
                self._connections.pop(conn, None)

    def _read_lines(self, conn: socket.socket, caller: Caller, kind: _Kind) -> None:
        buffer = bytearray()
        oversized = 0  # bytes of an oversized line so far (0: not inside one)
        oversized_head = b""
        last_request = time.monotonic()
        answered = False
        while not self._stop.is_set():
            try:
                chunk = conn.recv(65536)
            except socket.timeout:
                quiet = time.monotonic() - last_request
                if quiet > (kind.idle_s if answered else min(FIRST_REQUEST_TIMEOUT_S, kind.idle_s)):
                    self._note_oversized(caller, oversized_head, oversized)
                    return
                continue
            except OSError:
                chunk = b""
            if not chunk:
                self._note_oversized(caller, oversized_head, oversized)
                return
            buffer += chunk
            while True:
                newline = buffer.find(b"\n")
                if newline < 0:
                    if oversized:
                        oversized += len(buffer)
                        buffer.clear()
                    elif len(buffer) > MAX_REQUEST_BYTES:
                        # Refused now; audited at the line's end, with its true size.
                        oversized, oversized_head = len(buffer), bytes(buffer[:200])
                        buffer.clear()
                        _send(conn, self._reply_refusal(None, "too_large",
                                                        f"request too large: over {MAX_REQUEST_BYTES} bytes without a newline"))
                    break
                line = bytes(buffer[:newline])
                del buffer[: newline + 1]
                if oversized:
                    self._note_oversized(caller, oversized_head, oversized + newline)
                    oversized, oversized_head = 0, b""
                    continue
                if line.strip():
                    last_request, answered = time.monotonic(), True
                    if not _send(conn, self.handle_line(line, caller, allowed=kind.allowed)):
                        return
                    last_request = time.monotonic()

    def _note_oversized(self, caller: Caller, head: bytes, size: int) -> None:
        if size:
            self._audit_refusal(head, caller, "too_large", f"request too large: {size} bytes without a newline "
                                                            f"(over {MAX_REQUEST_BYTES})", size=size)

    # -- requests ----------------------------------------------------------------

    def handle_line(self, line: bytes, caller: Caller, *, allowed: frozenset[str] | None = None) -> dict[str, Any]:
        """One request line from ``caller`` → its reply (never raises).
        ``allowed``: the commands this socket takes (None: all)."""
        try:
            request = parse_request(line)
        except RequestError as err:
            code = "too_large" if str(err).startswith("request too large") else "invalid"
            return self._refusal(line, caller, code, str(err))
        needed = required_level(request)
        command = request.model_dump()
        if allowed is not None and request.cmd not in allowed:
            return self._refusal(command, caller, "invalid",
                                 f"the stop socket {self.stop_path} takes only {', '.join(sorted(allowed))}; "
                                 f"{request.cmd} goes to {self.path}")
        if request.on_behalf_of is not None or request.cmd == "login":
            if not may_act_for_others(caller):
                return self._refusal(command, caller, "denied",
                                     f"permission denied: only group {HMI_GROUP} may act on behalf of a user or "
                                     f"record a login; {caller.user} is not in it")
            if request.cmd == "login":
                return self._login(request, caller)
            try:  # from here on the panel's user, with its own groups: never more than it has
                caller = user_caller(request.on_behalf_of, caller.pid, self.groups, via="hmi")
            except KeyError:
                return self._refusal(command, caller, "denied",
                                     f"permission denied: no user {request.on_behalf_of!r} on this PC")
        if not caller.may(needed):
            reason = (f"permission denied: {request.cmd} needs group {self.groups[needed]}; "
                      f"{caller.user} has {caller.level.name.lower()} rights")
            return self._refusal(command, caller, "denied", reason)
        changes = request.cmd not in READ_ONLY
        stopping = request.cmd in STOP_COMMANDS
        if changes:
            problem = self.storage.problem() if self.storage is not None else ""
            if problem and not stopping:
                return self._refusal(command, caller, "refused", _unrecorded(problem))
            try:
                self.audit.record(command=command, outcome="requested", uid=caller.uid, user=caller.user,
                                  pid=caller.pid)
            except AuditWriteError as err:
                if not stopping:
                    return self._reply_refusal(command, "refused", _unrecorded(str(err)))
                # Stopping is never refused: the journal carries the record.
                log.error("stop command executed without its audit record", cmd=request.cmd, user=caller.user,
                          uid=caller.uid, pid=caller.pid, error=str(err))
        try:
            result = self._execute(request)
        except INPUT_ERRORS as err:  # a well-formed request naming what the cell has not (a joint): bad input
            return self._refusal(command, caller, "invalid", str(err))
        except (*REFUSAL_ERRORS, *MOTION_ERRORS, *CONFIG_ERRORS) as err:
            serial = getattr(err, "serial", None)
            return self._refusal(command, caller, "refused", str(err), serial=serial)
        except KNOWN_ERRORS as err:
            if isinstance(err, DriverError) and self.metrics is not None:
                self.metrics.driver_error(err)
            return self._refusal(command, caller, "error", str(err))
        except Exception as err:
            log.error("request failed", cmd=request.cmd, error=repr(err))
            return self._refusal(command, caller, "internal", f"internal error: {type(err).__name__}: {err}")
        if request.cmd == "status" and self.storage is not None:
            status = result["status"]
            status["storage"] = self.storage.status()
            status["attention"] = [*self.storage.attention(), *status.get("attention", [])]
        if changes:
            if "taught" in result:
                command = {**command, **result["taught"]}
            if "installed" in result:
                command = {**command, "installed": result["installed"]}
            try:
                self.audit.record(command=command, outcome="accepted", serial=result.get("serial"),
                                  uid=caller.uid, user=caller.user, pid=caller.pid)
            except AuditWriteError as err:
                # Executed, and its "requested" record is written; the guard has stopped the cell.
                result["audit"] = f"accepted record not written: {err}"
                log.error("command accepted without its audit record", cmd=request.cmd, error=str(err))
            log.info("command accepted", cmd=request.cmd, serial=result.get("serial"), user=caller.user)
        if self.metrics is not None:
            self.metrics.request(request.cmd, "accepted")
        return reply_ok(**result)

    def _login(self, request: Any, caller: Caller) -> dict[str, Any]:
        """Record a panel login: a failed one as a refusal of the panel's caller (rate-limited
        like every refusal), a good one as accepted, under ``"USER via hmi"``."""
        command = request.model_dump()
        try:
            if request.ok:
                self.audit.record(command=command, outcome="accepted", uid=caller.uid,
                                  user=f"{request.user} via hmi", pid=caller.pid)
            else:
                self.audit.record(command=command, outcome="refused", code="denied", uid=caller.uid,
                                  user=caller.user, pid=caller.pid,
                                  reason=f"login failed at the operator panel from {request.remote or '?'}")
        except AuditWriteError as err:
            return self._reply_refusal(command, "refused", _unrecorded(str(err)))
        return reply_ok(recorded=True)

    def _execute(self, request: Any) -> dict[str, Any]:
        c = self.controller
        cmd = request.cmd
        if cmd == "status":
            return {"status": c.status()}
        if cmd == "items":
            return {"items": c.items(request.limit)}
        if cmd == "logs":
            return {"logs": c.logs(request.lines)}
        if cmd == "item":
            return {"item": c.item(request.item)}
        if cmd == "picture":
            return {"picture": c.picture(request.item, request.kind)}
        if cmd == "events":  # who acted: the audit log's records of the commands, beside the state changes
            return {"transitions": c.transitions(request.limit),
                    "actions": commands_recorded(self.audit.tail(request.limit * 3), request.limit)}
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
        elif cmd == "teach":  # the reply and the audit record carry the old and the new posture
            return c.teach(request.name)
        elif cmd == "calibrate_run":
            return c.calibrate_run(request.model_dump(exclude={"cmd"}))
        elif cmd == "calibrate_install":  # the reply and the audit record carry the files and the change
            return c.calibrate_install(request.run)
        else:  # pragma: no cover - the union has no other members
            raise RequestError(f"unknown cmd {cmd!r}")
        return {"serial": serial, "accepted": True}

    def _refusal(self, command: Any, caller: Caller, code: str, reason: str, serial: int | None = None) -> dict:
        self._audit_refusal(command, caller, code, reason, serial=serial)
        return self._reply_refusal(command, code, reason, serial=serial, user=caller.user)

    def _audit_refusal(self, command: Any, caller: Caller, code: str, reason: str, *, serial: int | None = None,
                       size: int | None = None) -> None:
        try:
            self.audit.record(command=command, outcome="refused", code=code, reason=reason, serial=serial,
                              uid=caller.uid, user=caller.user, pid=caller.pid, size=size)
        except AuditWriteError as err:  # the storage guard has it; the refusal stands
            log.error("refusal not in the audit log", error=str(err))

    def _reply_refusal(self, command: Any, code: str, reason: str, *, serial: int | None = None,
                       user: str = "") -> dict:
        log.warning("request refused", code=code, reason=reason, user=user)
        if self.metrics is not None:
            self.metrics.request(command.get("cmd", "?") if isinstance(command, dict) else "?", code)
        return reply_error(code, reason, **({"serial": serial} if serial else {}))


def commands_recorded(entries: list[dict[str, Any]], limit: int) -> list[dict[str, Any]]:
    """The last ``limit`` commands of the audit log's ``entries`` (accepted and refused; the
    ``requested`` records, summaries and unparseable lines left out), in the words an events
    list shows: time, user, cmd, outcome, serial, reason.

    >>> commands_recorded([{"time": "t1", "user": "ann via hmi", "command": {"cmd": "start"}, "outcome": "requested"},
    ...                    {"time": "t2", "user": "ann via hmi", "command": {"cmd": "start"}, "outcome": "accepted",
    ...                     "serial": 3, "uid": 1000, "pid": 7},
    ...                    {"time": "t3", "user": "bob", "command": {"raw": "{x"}, "outcome": "refused"}], 10)
    [{'time': 't2', 'user': 'ann via hmi', 'cmd': 'start', 'outcome': 'accepted', 'serial': 3}]
    """
    actions = []
    for entry in entries:
        command = entry.get("command")
        if entry.get("outcome") not in ("accepted", "refused") or not isinstance(command, dict) \
                or not isinstance(command.get("cmd"), str):
            continue
        action = {"time": entry.get("time"), "user": entry.get("user"), "cmd": command["cmd"],
                  "outcome": entry["outcome"]}
        for key in ("serial", "code", "reason"):
            if entry.get(key) is not None:
                action[key] = entry[key]
        for key in ("mode", "item", "outcome", "joint", "name"):  # what the command was about
            if isinstance(command.get(key), (str, bool)):
                action.setdefault("args", {})[key] = command[key]
        actions.append(action)
    return actions[-limit:]


def _unrecorded(problem: str) -> str:
    return (f"{problem}: commands that change the cell are refused until its records can be written again "
            "(stop, abort and E-stop still work)")


def _send(conn: socket.socket, reply: dict[str, Any]) -> bool:
    data = (json.dumps(reply, separators=(",", ":"), allow_nan=False, default=str) + "\n").encode()
    try:
        conn.settimeout(5.0)
        conn.sendall(data)
        conn.settimeout(POLL_S)
    except OSError:
        return False
    return True
