"""The PackML server, read and called by an independent client (node-opcua) and by asyncua's."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import time

import pytest

from cellctl.errors import ConfigError
from cellctl.ledger import Ledger
from cellctl.plant.opcua import PackMLServer
from cellctl.plant.settings import OpcUaSettings, hash_password
from cellctl.plant.tags import TagSource
from cellctl.supervisor.packml import PackMLMachine, State

from . import node_parts
from .conftest import free_port

PARTS = node_parts.ensure()
pytestmark = pytest.mark.skipif(isinstance(PARTS, str), reason=str(PARTS))
PASSWORDS = {"olga": "operator pw", "max": "maint pw", "vic": "view pw"}


class MachineController:
    """The Controller protocol's ``status()``/``command()`` on a real PackML machine (no devices)."""

    def __init__(self) -> None:
        self.machine = PackMLMachine()
        self.commands: list[tuple[str, dict]] = []

    def status(self) -> dict:
        return self.machine.snapshot()

    def command(self, name: str, **args) -> int:
        self.commands.append((name, args))
        if name == "mode":
            self.machine.set_mode(args["mode"], source=args["source"])
        else:
            self.machine.command(name, source=args["source"])
        return len(self.commands)


class Audit(list):
    """The audit callback: keeps the entries; raises while ``failing`` (a full disk)."""

    failing = False

    def __call__(self, entry: dict) -> None:
        if self.failing:
            raise OSError(28, "No space left on device")
        self.append(entry)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    nodeset, _modules = PARTS
    folder = tmp_path_factory.mktemp("opcua")
    ledger = Ledger.open(folder / "ledger.sqlite3")
    for n in range(3):
        ledger.add_item(f"r{n}")
        ledger.reject(f"r{n}", "torn")
    controller = MachineController()
    audit = Audit()
    users = {name: {"role": role, "password_hash": hash_password(PASSWORDS[name], iterations=1000)}
             for name, role in (("olga", "operator"), ("max", "maint"), ("vic", "view"))}
    settings = OpcUaSettings(endpoint=f"opc.tcp://127.0.0.1:{free_port()}/cellctl/", nodeset=nodeset,
                             cell="cell-4", users=users)
    server = PackMLServer(settings, controller, TagSource(controller.status, ledger.item_counts).read,
                          audit=audit).start()
    yield settings, controller, audit, server
    server.close()
    ledger.close()


def _node_client(settings, *login: str) -> dict:
    _nodeset, modules = PARTS
    done = subprocess.run(["node", str(node_parts.CLIENT), settings.endpoint, settings.cell, *login],
                          capture_output=True, text=True, timeout=120, env={**os.environ, "NODE_PATH": str(modules)})
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads([line for line in done.stdout.splitlines() if line.startswith("{")][-1])


def test_an_independent_client_reads_the_packml_state_and_anonymous_calls_are_refused(served):
    settings, controller, audit, _server = served
    seen = _node_client(settings)
    status = controller.status()
    assert seen["packml_namespace"] is True
    assert seen["state_current"] == status["state_current"] == int(State.STOPPED)
    assert seen["unit_mode_current"] == status["unit_mode_current"]
    assert (seen["base_state"], seen["machine_state"], seen["execute_state"]) == ("Cleared", "Stopped", "")
    assert seen["processed"] == [3] and seen["defective"] == [3]  # three rejected items in the ledger
    assert "BadUserAccessDenied" in seen["stop_call"]
    assert controller.commands == []
    assert audit[-1]["user"] == "anonymous" and audit[-1]["outcome"] == "refused"


async def _call(settings, user: str | None, path: str, *args):
    from asyncua import Client, ua

    client = Client(settings.endpoint)
    if user is not None:
        client.set_user(user)
        client.set_password(PASSWORDS[user])
    async with client:
        idx = await client.get_namespace_index("urn:cellctl")
        method = client.get_node(f"ns={idx};s={settings.cell}.{path}")
        parent = client.get_node(f"ns={idx};s={settings.cell}" + ("." + path.rsplit(".", 1)[0] if "." in path else ""))
        try:
            await parent.call_method(method, *[ua.Variant(a, ua.VariantType.Int32) for a in args])
        except ua.UaStatusCodeError as err:
            return type(err).__name__
        return "Good"


def test_users_have_the_socket_api_levels_and_every_call_is_audited(served):
    settings, controller, audit, _server = served
    assert asyncio.run(_call(settings, "vic", "BaseStateMachine.MachineState.Reset")) == "BadUserAccessDenied"
    assert asyncio.run(_call(settings, "olga", "SetUnitMode", 3)) == "BadUserAccessDenied"  # manual needs maint
    assert asyncio.run(_call(settings, "max", "SetUnitMode", 2)) == "Good"
    assert asyncio.run(_call(settings, "olga", "SetUnitMode", 1)) == "Good"
    assert asyncio.run(_call(settings, "olga", "SetUnitMode", 7)) == "BadInvalidArgument"
    assert controller.commands == [("mode", {"mode": "maintenance", "source": "opcua"}),
                                   ("mode", {"mode": "production", "source": "opcua"})]
    assert [(e["user"], e["role"], e["command"], e["outcome"]) for e in audit[-7:]] == [
        ("vic", "view", "reset", "refused"), ("olga", "operator", "mode manual", "refused"),
        ("max", "maint", "mode maintenance", "requested"), ("max", "maint", "mode maintenance", "accepted"),
        ("olga", "operator", "mode production", "requested"), ("olga", "operator", "mode production", "accepted"),
        ("olga", "operator", "mode", "refused")]


def test_a_command_the_cell_refuses_is_bad_invalid_state(served):
    settings, controller, audit, _server = served
    # Start from Stopped: the machine refuses it (Reset first).
    assert asyncio.run(_call(settings, "olga", "BaseStateMachine.MachineState.ExecuteState.Start")) == "BadInvalidState"
    assert [e["outcome"] for e in audit[-2:]] == ["requested", "refused"]  # audited before it reached the cell
    assert "Start refused in state Stopped" in audit[-1]["reason"]


def test_a_wrong_password_is_refused_and_audited(served):
    settings, _controller, audit, _server = served
    from asyncua import Client, ua

    async def login():
        client = Client(settings.endpoint)
        client.set_user("olga")
        client.set_password("guess")
        try:
            async with client:
                return "logged in"
        except ua.UaStatusCodeError as err:
            return type(err).__name__

    assert asyncio.run(login()) == "BadUserAccessDenied"
    assert audit[-1]["command"] == "login" and audit[-1]["user"] == "olga" and audit[-1]["outcome"] == "refused"


def test_the_values_follow_the_machine(served):
    settings, controller, _audit, _server = served
    from asyncua import Client

    async def follow() -> tuple[int, str]:
        async with Client(settings.endpoint) as client:
            idx = await client.get_namespace_index("urn:cellctl")
            state = client.get_node(f"ns={idx};s={settings.cell}.Status.StateCurrent")
            execute = client.get_node(f"ns={idx};s={settings.cell}.BaseStateMachine.MachineState.ExecuteState.CurrentState")
            controller.machine.command("reset")
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and await state.read_value() != int(State.RESETTING):
                await asyncio.sleep(0.01)
            return await state.read_value(), (await execute.read_value()).Text

    assert asyncio.run(follow()) == (int(State.RESETTING), "Resetting")
    controller.machine.command("stop")


def test_a_missing_nodeset_is_one_line(tmp_path):
    settings = OpcUaSettings(nodeset=tmp_path / "none.xml")
    with pytest.raises(ConfigError, match=r"^opcua.nodeset: .*none.xml: no such file \(the PackML model"):
        PackMLServer(settings, MachineController(), lambda: {})


def test_a_call_that_cannot_be_audited_is_not_carried_out(served):
    settings, controller, audit, _server = served
    before = list(controller.commands)
    audit.failing = True
    try:
        result = asyncio.run(_call(settings, "olga", "BaseStateMachine.MachineState.Reset"))
    finally:
        audit.failing = False
    assert result == "BadInternalError" and controller.commands == before
