"""The cell's PackML server: OPC UA (asyncua) with the PackML companion model.

The official information model (OPC 30050, ``Opc.Ua.PackML.NodeSet2.xml``,
namespace ``http://opcfoundation.org/UA/PackML/``) is imported from the file
``opcua.nodeset`` names (docs/install.md says where a cell PC gets it) and the
cell is one ``PackMLBaseObjectType`` instance under ``Objects``, node ids
``ns=<urn:cellctl>;s=<cell>.<path>`` (docs/plant.md has the tree):

==========================================  =================================================
node (under the cell)                       value
==========================================  =================================================
``Status.StateCurrent``                     PackML state number (PackTags; cellctl's namespace)
``Status.UnitModeCurrent``                  unit mode number (1 production, 2 maintenance, 3 manual)
``Status.MachSpeed`` / ``CurMachSpeed``     items per minute: nominal / over the last minute
``Admin.ProdProcessedCount``                ``[PackMLCountDataType]``: items placed + rejected
``Admin.ProdDefectiveCount``                ``[PackMLCountDataType]``: items rejected
``Admin.StopReason``                        ``PackMLAlarmDataType``: the cycle's last error
``Admin.Warning``                           ``[PackMLAlarmDataType]``: what an operator must do
``BaseStateMachine.CurrentState``           Aborting / Aborted / Cleared
``…MachineState.CurrentState``              Stopped / Stopping / Clearing / Running
``…MachineState.ExecuteState.CurrentState``  Idle / Starting / Execute / Held / …
==========================================  =================================================

Methods: ``BaseStateMachine.Abort``/``Clear``, ``MachineState.Stop``/``Reset``,
``ExecuteState.Start``/``Hold``/``Unhold``/``Suspend``/``Unsuspend``/
``ToComplete``/``Reset`` and ``SetUnitMode(UnitMode)``; each becomes the
Controller's ``command(name)``.

Access: the same rules as the socket API (:mod:`cellctl.daemon.access`).
Anonymous sessions read and browse only: their Call and Write requests are
refused (``BadUserAccessDenied``) before any method runs.  A user of
``opcua.users`` logs in with name and password (PBKDF2 hash in the
configuration) and has the level of its role; a method needs the level the
socket API needs for the same command.  Every call and every refused login
is handed to ``audit`` (one dict: ``via``, ``user``, ``role``, ``command``,
``outcome``, ``reason``).  Values follow ``tags()`` every
``update_period_s`` (50 ms by default).  As on the socket API, a call is
audited ``requested`` before it reaches the cell (not audited: not done,
``BadInternalError``), then ``accepted`` or ``refused``.

The server runs its asyncio loop in a thread of its own (``cellctl-opcua``);
:meth:`PackMLServer.start` returns once it listens, :meth:`PackMLServer.close`
joins it.
"""

from __future__ import annotations

import asyncio
import contextvars
import threading
from collections.abc import Callable
from datetime import datetime, timezone
from typing import Any

from cellctl.daemon.access import COMMAND_LEVEL, MODE_LEVEL, Level
from cellctl.errors import KNOWN_ERRORS, ConfigError
from cellctl.logs import get_logger
from cellctl.plant.settings import OpcUaSettings, check_password
from cellctl.supervisor.packml import State

log = get_logger("plant.opcua")

PACKML_URI = "http://opcfoundation.org/UA/PackML/"
CELLCTL_URI = "urn:cellctl"
PACKML_BASE_OBJECT_TYPE = 6  # ns=PackML;i=6 PackMLBaseObjectType
ROLE_LEVEL = {"view": Level.VIEW, "operator": Level.OPERATOR, "maint": Level.MAINT}
#: (state machine path under BaseStateMachine, method name) -> Controller command.
METHODS: dict[tuple[str, str], str] = {
    ("", "Abort"): "abort", ("", "Clear"): "clear",
    ("MachineState", "Stop"): "stop", ("MachineState", "Reset"): "reset",
    ("MachineState.ExecuteState", "Start"): "start", ("MachineState.ExecuteState", "Hold"): "hold",
    ("MachineState.ExecuteState", "Unhold"): "unhold", ("MachineState.ExecuteState", "Suspend"): "suspend",
    ("MachineState.ExecuteState", "Unsuspend"): "unsuspend",
    ("MachineState.ExecuteState", "ToComplete"): "complete", ("MachineState.ExecuteState", "Reset"): "reset",
}
UNIT_MODES = {1: "production", 2: "maintenance", 3: "manual"}
#: Admin variables of the model this server fills (the type's optional ones).
ADMIN_VARIABLES = ("ProdProcessedCount", "ProdDefectiveCount", "StopReason", "Warning")

# The user of the request being processed: asyncua checks a request's permission and
# runs its methods in the task of the client's connection, so a context variable set in
# the check is the one the method sees.
_caller: contextvars.ContextVar[Any] = contextvars.ContextVar("opcua_caller", default=None)


def state_path(state: int) -> tuple[str, str, str]:
    """The CurrentState of the base, machine and execute state machines of OPC 30050.

    >>> state_path(int(State.EXECUTE)), state_path(int(State.ABORTED)), state_path(int(State.STOPPED))
    (('Cleared', 'Running', 'Execute'), ('Aborted', '', ''), ('Cleared', 'Stopped', ''))
    """
    try:
        s = State(state)
    except ValueError:
        return "", "", ""
    if s in (State.ABORTING, State.ABORTED):
        return s.title, "", ""
    if s in (State.CLEARING, State.STOPPED, State.STOPPING):
        return "Cleared", s.title, ""
    return "Cleared", "Running", s.title


def _asyncua():
    try:
        import asyncua
        from asyncua.crypto.permission_rules import PermissionRuleset, User, UserRole
    except ImportError as err:  # the plant extra
        raise ConfigError("opcua: needs asyncua (pip install 'cellctl[plant]')") from err
    return asyncua, PermissionRuleset, User, UserRole


class PackMLServer:
    """The OPC UA server of one cell.

    ``controller``: the Controller protocol (``command(name, **args)``);
    ``tags()``: :func:`cellctl.plant.tags.cell_tags`; ``audit(entry)``: told of
    every call and refused login.
    """

    def __init__(self, settings: OpcUaSettings, controller: Any, tags: Callable[[], dict[str, Any]], *,
                 audit: Callable[[dict[str, Any]], None] = lambda entry: None) -> None:
        if not settings.nodeset.is_file():
            raise ConfigError(f"opcua.nodeset: {settings.nodeset}: no such file (the PackML model "
                              "Opc.Ua.PackML.NodeSet2.xml; docs/install.md says how to get it)")
        self.settings = settings
        self.controller = controller
        self._tags = tags
        self._audit = audit
        self._ua, self._ruleset_base, self._user_class, self._roles = _asyncua()
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._stopping: asyncio.Event | None = None
        self._failure: BaseException | None = None
        self._nodes: dict[str, Any] = {}
        self._written: dict[str, Any] = {}
        self.problem = ""

    # -- lifecycle -----------------------------------------------------------

    def start(self, timeout_s: float = 60.0) -> "PackMLServer":
        self._thread = threading.Thread(target=self._thread_main, name="cellctl-opcua", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout_s):
            raise ConfigError(f"opcua: the server did not start within {timeout_s:g} s")
        if self._failure is not None:
            self._thread.join(timeout=5)
            failure = self._failure
            if isinstance(failure, KNOWN_ERRORS):
                raise failure
            raise ConfigError(f"opcua: cannot serve {self.settings.endpoint}: "
                              f"{type(failure).__name__}: {failure}") from failure
        log.info("opcua serving", endpoint=self.settings.endpoint, cell=self.settings.cell)
        return self

    def close(self) -> None:
        if self._thread is None:
            return
        if self._loop is not None and self._stopping is not None:
            self._loop.call_soon_threadsafe(self._stopping.set)
        self._thread.join(timeout=10)
        self._thread = None

    def __enter__(self) -> "PackMLServer":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _thread_main(self) -> None:
        try:
            asyncio.run(self._serve())
        except BaseException as err:  # noqa: BLE001 -- reported to start() or as the problem
            if not self._ready.is_set():
                self._failure = err
                self._ready.set()
            else:
                self.problem = f"opcua server stopped: {type(err).__name__}: {err}"
                log.error("opcua", message=self.problem)

    async def _serve(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stopping = asyncio.Event()
        server = await self._build()
        async with server:
            self._ready.set()
            while not self._stopping.is_set():
                try:
                    await self._update()
                except KNOWN_ERRORS as err:
                    self.problem = f"opcua: cell values not readable: {err}"
                try:
                    await asyncio.wait_for(self._stopping.wait(), self.settings.update_period_s)
                except asyncio.TimeoutError:
                    pass

    # -- the address space -----------------------------------------------------

    async def _build(self) -> Any:
        ua = self._ua.ua
        server = self._ua.Server(user_manager=_Users(self))
        await server.init()
        server.set_endpoint(self.settings.endpoint)
        server.set_server_name(f"cellctl {self.settings.cell}")
        policy = {"None": ua.SecurityPolicyType.NoSecurity,
                  "Basic256Sha256_Sign": ua.SecurityPolicyType.Basic256Sha256_Sign,
                  "Basic256Sha256_SignAndEncrypt": ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt,
                  }[self.settings.security_policy]
        server.set_security_policy([policy], permission_ruleset=_rules(self))
        if self.settings.certificate is not None and self.settings.private_key is not None:
            await server.load_certificate(str(self.settings.certificate))
            await server.load_private_key(str(self.settings.private_key))
        try:
            await server.import_xml(str(self.settings.nodeset))
        except Exception as err:  # noqa: BLE001 -- a damaged or foreign file: one line
            raise ConfigError(f"opcua.nodeset: {self.settings.nodeset}: not a loadable PackML nodeset "
                              f"({type(err).__name__}: {str(err)[:120]})") from err
        pns = await server.get_namespace_index(PACKML_URI)
        idx = await server.register_namespace(CELLCTL_URI)
        name = self.settings.cell
        cell = await server.nodes.objects.add_object(ua.NodeId(name, idx), ua.QualifiedName(name, idx),
                                                     objecttype=ua.NodeId(PACKML_BASE_OBJECT_TYPE, pns),
                                                     )
        status = await cell.get_child(f"{pns}:Status")
        admin = await cell.get_child(f"{pns}:Admin")
        machines = await cell.get_child(f"{pns}:BaseStateMachine")
        node = self._nodes
        node["StateCurrent"] = await status.add_variable(ua.NodeId(f"{name}.Status.StateCurrent", idx),
                                                         ua.QualifiedName("StateCurrent", idx), 0, ua.VariantType.Int32)
        for child in ("UnitModeCurrent", "MachSpeed", "CurMachSpeed"):
            node[child] = await status.get_child(f"{pns}:{child}")
        admin_type = server.get_node(ua.NodeId(5, pns))  # PackMLAdminObjectType
        for child in ADMIN_VARIABLES:
            declaration = await admin_type.get_child(f"{pns}:{child}")
            variable = await admin.add_variable(ua.NodeId(f"{name}.Admin.{child}", idx), ua.QualifiedName(child, pns),
                                                None, datatype=await declaration.read_data_type())
            await variable.write_value_rank(await declaration.read_value_rank())
            node[child] = variable
        node["base"] = await machines.get_child("0:CurrentState")
        node["machine"] = await machines.get_child([f"{pns}:MachineState", "0:CurrentState"])
        node["execute"] = await machines.get_child([f"{pns}:MachineState", f"{pns}:ExecuteState", "0:CurrentState"])
        for (path, method), command in METHODS.items():
            parent = machines
            for part in filter(None, path.split(".")):
                parent = await parent.get_child(f"{pns}:{part}")
            node_id = ua.NodeId(f"{name}.BaseStateMachine.{path + '.' if path else ''}{method}", idx)
            await parent.add_method(node_id, ua.QualifiedName(method, pns), self._method(command), [], [])
        set_mode = await cell.get_child(f"{pns}:SetUnitMode")
        server.link_method(set_mode, self._set_unit_mode)
        await (await cell.get_child(f"{pns}:PackMLVersion")).write_value("OPC 30050 v1.01")
        await (await cell.get_child(f"{pns}:TagID")).write_value(name)
        self._pns = pns
        return server

    async def _update(self) -> None:
        ua = self._ua.ua
        # In a worker thread: the cell's status() takes the cell's locks, the loop serves clients meanwhile.
        tags = await asyncio.get_running_loop().run_in_executor(None, self._tags)
        base, machine, execute = state_path(tags["state_current"])
        now = datetime.now(timezone.utc)
        values: dict[str, Any] = {
            "StateCurrent": ua.Variant(tags["state_current"], ua.VariantType.Int32),
            "UnitModeCurrent": ua.Variant(tags["unit_mode_current"], ua.VariantType.Int32),
            "MachSpeed": ua.Variant(tags["mach_speed"], ua.VariantType.Float),
            "CurMachSpeed": ua.Variant(round(tags["cur_mach_speed"], 3), ua.VariantType.Float),
            "base": ua.Variant(ua.LocalizedText(base), ua.VariantType.LocalizedText),
            "machine": ua.Variant(ua.LocalizedText(machine), ua.VariantType.LocalizedText),
            "execute": ua.Variant(ua.LocalizedText(execute), ua.VariantType.LocalizedText),
            "ProdProcessedCount": ("count", tags["processed"]),
            "ProdDefectiveCount": ("count", tags["defective"]),
            "StopReason": ("stop", tags["stop_reason"]),
            "Warning": ("warnings", tuple(f"{a['what']}: {a['do']}" for a in tags["attention"])),
        }
        for key, value in values.items():
            if self._written.get(key) == value:
                continue
            await self._nodes[key].write_value(self._variant(value, now))
            self._written[key] = value

    def _variant(self, value: Any, now: datetime) -> Any:
        ua = self._ua.ua
        if not isinstance(value, tuple):
            return value
        kind, data = value
        if kind == "count":
            return ua.Variant([ua.PackMLCountDataType(ID=1, Name="items", Unit=self._piece(), Count=int(data),
                                                      AccCount=int(data))], ua.VariantType.ExtensionObject)
        if kind == "stop":
            return ua.Variant(ua.PackMLAlarmDataType(ID=1 if data else 0, Value=0, Message=data, Category=0,
                                                     DateTime=now, AckDateTime=now, Trigger=bool(data)),
                              ua.VariantType.ExtensionObject)
        return ua.Variant([ua.PackMLAlarmDataType(ID=n + 1, Value=0, Message=text, Category=0, DateTime=now,
                                                  AckDateTime=now, Trigger=True) for n, text in enumerate(data)],
                          ua.VariantType.ExtensionObject)

    def _piece(self) -> Any:
        """The unit "piece": UNECE Rec. 20 code H87 as OPC UA Part 8 encodes it in EUInformation."""
        ua = self._ua.ua
        code = "H87"
        unit_id = (ord(code[0]) << 16) | (ord(code[1]) << 8) | ord(code[2])
        return ua.EUInformation(NamespaceUri="http://www.opcfoundation.org/UA/units/un/cefact", UnitId=unit_id,
                                DisplayName=ua.LocalizedText("pcs"), Description=ua.LocalizedText("piece"))

    # -- methods -----------------------------------------------------------------

    def _method(self, command: str) -> Callable[..., Any]:
        async def call(_parent: Any, *_args: Any) -> Any:
            return await self._command(command, COMMAND_LEVEL[command], {})

        return call

    async def _set_unit_mode(self, _parent: Any, mode: Any = None, *_rest: Any) -> Any:
        value = getattr(mode, "Value", mode)
        name = UNIT_MODES.get(value) if isinstance(value, int) else None
        if name is None:
            self._record("mode", "refused", f"unit mode {value!r} is not 1, 2 or 3")
            return self._ua.ua.StatusCode(self._ua.ua.StatusCodes.BadInvalidArgument)
        return await self._command("mode", MODE_LEVEL[name], {"mode": name})

    async def _command(self, command: str, level: Level, args: dict[str, Any]) -> Any:
        """Check the caller's level, audit, then hand the command to the cell (audit first,
        as the socket API: a call that could not be audited is not carried out)."""
        ua = self._ua.ua
        name = f"{command} {args['mode']}" if "mode" in args else command
        user = _caller.get()
        role = self.settings.users[user.name].role if user is not None and user.name in self.settings.users else None
        if role is None or ROLE_LEVEL[role] < level:
            self._record(name, "refused", f"needs {level.name.lower()}, caller is {role or 'anonymous'}")
            return ua.StatusCode(ua.StatusCodes.BadUserAccessDenied)
        if not self._record(name, "requested", ""):
            return ua.StatusCode(ua.StatusCodes.BadInternalError)
        try:
            await asyncio.get_running_loop().run_in_executor(
                None, lambda: self.controller.command(command, source="opcua", **args))
        except KNOWN_ERRORS as err:
            self._record(name, "refused", str(err))
            return ua.StatusCode(ua.StatusCodes.BadInvalidState)
        self._record(name, "accepted", "")
        return []

    def _record(self, command: str, outcome: str, reason: str) -> bool:
        """Hand one entry to ``audit``; False when it could not be written (said in the log)."""
        user = _caller.get()
        name = getattr(user, "name", None)
        entry = {"via": "opcua", "user": name or "anonymous",
                 "role": self.settings.users[name].role if name in self.settings.users else None,
                 "command": command, "outcome": outcome, "reason": reason,
                 "time": datetime.now(timezone.utc).isoformat(timespec="milliseconds")}
        try:
            self._audit(entry)
        except Exception as err:  # noqa: BLE001 -- an audit that cannot write is said, the call refused
            log.error("opcua audit failed", error=repr(err), entry=entry)
            return False
        return True


def _rules(server: PackMLServer) -> Any:
    """The permission ruleset: anonymous read-only, no client writes, calls for users."""
    ua = server._ua.ua
    call = ua.NodeId(ua.ObjectIds.CallRequest_Encoding_DefaultBinary)
    write = ua.NodeId(ua.ObjectIds.WriteRequest_Encoding_DefaultBinary)
    forbidden = {ua.NodeId(i) for i in (
        ua.ObjectIds.AddNodesRequest_Encoding_DefaultBinary, ua.ObjectIds.DeleteNodesRequest_Encoding_DefaultBinary,
        ua.ObjectIds.AddReferencesRequest_Encoding_DefaultBinary,
        ua.ObjectIds.DeleteReferencesRequest_Encoding_DefaultBinary,
        ua.ObjectIds.RegisterServerRequest_Encoding_DefaultBinary,
        ua.ObjectIds.RegisterServer2Request_Encoding_DefaultBinary)}
    anonymous = server._roles.Anonymous

    class Rules(server._ruleset_base):
        def check_validity(self, user: Any, action_type_id: Any, body: Any) -> bool:
            _caller.set(user if user is not None and user.role is not anonymous else None)
            if action_type_id in forbidden or action_type_id == write:
                return False
            if action_type_id == call and (user is None or user.role is anonymous):
                server._record("call", "refused", "anonymous sessions are read-only")
                return False
            return True

    return Rules()


class _Users:
    """asyncua's user manager: anonymous, or a user of ``opcua.users`` with its password."""

    def __init__(self, server: PackMLServer) -> None:
        self._server = server

    def get_user(self, iserver: Any, username: str | None = None, password: str | None = None,
                 certificate: Any = None) -> Any:
        user_class, roles = self._server._user_class, self._server._roles
        if username is None and not certificate:
            return user_class(role=roles.Anonymous)
        entry = self._server.settings.users.get(username or "")
        if entry is not None and check_password(entry.password_hash, password or ""):
            return user_class(role=roles.User, name=username)
        self._server._audit({"via": "opcua", "user": username or "certificate", "role": None, "command": "login",
                             "outcome": "refused", "reason": "unknown user or wrong password",
                             "time": datetime.now(timezone.utc).isoformat(timespec="milliseconds")})
        return None
