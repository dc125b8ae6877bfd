"""``cellctl sim up --mqtt URL``: the item events of a whole simulated cell at an
independent peer (``mosquitto_sub``) through a broker that goes away and a daemon
that is SIGKILLed; ``--cells 3`` on one broker as ``cellctl plant status`` sees it.

Everything is a real process on the real protocols: Debian's mosquitto (started
here on 127.0.0.1), ``cellctl sim up`` (``sim serve`` and the daemon in their own
processes), ``cellctl sim feed``'s feeder, the operator's CLI, ``mosquitto_sub`` with a
persistent QoS 1 session, node-opcua for the PackML nodes.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from tests.cellctl.plant.conftest import NEEDS_MOSQUITTO, Mosquitto, Subscriber, broker, cell_file, free_port  # noqa: F401
from sim_backends.up import BeltFeeder
from tests.cellctl.plant import node_parts

REPO = Path(__file__).resolve().parents[2]
pytestmark = [NEEDS_MOSQUITTO, pytest.mark.slow]
# The operator's day test's plant speed: at 4 a loaded 2-core machine let a streamed
# move's following error fault the drive.
SPEED = 2.0
ITEMS = 12
# How long the broker stays away at least (the figure; the cell's work during
# it -- a batch of items, a SIGKILL, a restart, another batch -- takes about as long).
BROKER_AWAY_S = 60.0
# The suite runs the same scenario smaller, to keep CI within its time: the issue's
# figures (12 items, 60 s away) come from bench/plant_sim_up.py (docs/plant.md).
CI_ITEMS = 6
CI_BROKER_AWAY_S = 20.0


class Up:
    """``cellctl sim up --json`` in a subprocess and the CLI against its cells."""

    def __init__(self, folder: Path, *args: str) -> None:
        self.folder = folder
        self.log = open(folder.parent / "sim-up.stderr", "wb")
        self.process = subprocess.Popen([sys.executable, "-m", "cellctl", "sim", "up", "--state-dir", str(folder),
                                         "--json", *args], cwd=REPO, stdout=subprocess.PIPE, stderr=self.log,
                                        stdin=subprocess.DEVNULL)
        box: dict[str, bytes] = {}
        reader = threading.Thread(target=lambda: box.setdefault("line", self.process.stdout.readline()), daemon=True)
        reader.start()
        reader.join(300.0)
        assert box.get("line"), f"no JSON line from sim up; see {self.log.name}"
        self.line = json.loads(box["line"])

    def cells(self) -> list[dict]:
        return self.line.get("cells") or [self.line]

    def cli(self, socket: str, *args: str, timeout_s: float = 120.0) -> str:
        done = subprocess.run([sys.executable, "-m", "cellctl", *args, "--socket", socket], cwd=REPO,
                              capture_output=True, text=True, timeout=timeout_s)
        assert done.returncode == 0, f"cellctl {' '.join(args)}: rc {done.returncode}\n{done.stdout}{done.stderr}"
        return done.stdout

    def status(self, socket: str) -> dict:
        return json.loads(self.cli(socket, "status", "--json"))

    def stop(self) -> int:
        self.process.send_signal(signal.SIGTERM)
        return self.process.wait(180.0)

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait(30.0)
        self.process.stdout.close()
        self.log.close()


def wait_until(predicate, timeout_s: float, what: str, poll_s: float = 0.5):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(poll_s)
    raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")


def ledger_items(ledger: Path) -> list[tuple[str, str]]:
    """(item id, state) of every item, in the order recorded, read-only (the daemon may write)."""
    with sqlite3.connect(f"file:{ledger}?mode=ro", uri=True, timeout=10) as raw:
        return [tuple(row) for row in raw.execute("SELECT item_id, state FROM items ORDER BY rowid")]


def outbox_ids(ledger: Path) -> list[str]:
    with sqlite3.connect(f"file:{ledger}?mode=ro", uri=True, timeout=10) as raw:
        return [row[0] for row in raw.execute("SELECT event_id FROM outbox ORDER BY seq")]


# The command that takes the cell from each rest state towards Execute.
REST_COMMAND = {"Aborted": "clear", "Stopped": "reset", "Complete": "reset", "Idle": "start", "Held": "unhold",
                "Suspended": "unsuspend"}


class Operator:
    """Keeps one simulated cell producing until a number of items is placed: feeds the
    next item (``cellctl sim feed``'s :class:`BeltFeeder`) while fewer than two are under way, and brings the
    cell back after an abort that left no item open (``clear``, ``reset``, ``start``).

    On a loaded 2-core machine a drive can fault on a following error: the cell aborts
    (the item in hand, if any, flagged); the operator's recovery and another item keep
    the run going, and the events of such an item are checked like every other's."""

    def __init__(self, up: Up, cell: dict) -> None:
        self.up, self.cell = up, cell
        self.socket, self.ledger = cell["socket"], Path(cell["ledger"])
        self.fed = 0
        self.recoveries: list[str] = []
        # `cellctl sim feed`'s feeder, one step at a time: it never waits on a belt that stands.
        self.feeder = BeltFeeder(cell["cameras"], 10_000, prefix="test")

    def plant(self, method: str, path: str, body: dict | None = None) -> dict:
        """A request to the simulator's frame server (the plant: items, safety inputs)."""
        data = json.dumps(body).encode() if body is not None else None
        request = urllib.request.Request(self.cell["cameras"] + path, data=data, method=method,
                                         headers={"Content-Type": "application/json"})
        with urllib.request.urlopen(request, timeout=15.0) as reply:
            return json.loads(reply.read() or b"{}")

    def states(self) -> list[str]:
        return [state for _item, state in ledger_items(self.ledger)]

    def placed(self) -> int:
        return self.states().count("placed")

    def between_items(self) -> bool:
        status = self.up.status(self.socket)
        return status["state"] == "Execute" and not (status.get("cycle") or {}).get("item")

    def to_execute(self, timeout_s: float = 180.0) -> None:
        """Clear / Reset / Start, one at a time, until the cell is in Execute; an abort
        that is not the first start is a recovery (counted, with its reason)."""
        deadline = time.monotonic() + timeout_s
        while True:
            status = self.up.status(self.socket)
            state = status["state"]
            if state == "Execute":
                return
            assert time.monotonic() < deadline, f"the cell did not reach Execute: {state}"
            if state == "Aborted":
                self.recoveries.append(str(status.get("acting_error") or (status.get("cycle") or {}).get("last_error")))
                # A latched interlock trip (the coupler's watchdog on a stalled machine): the
                # reset button's rising edge issues Clear, as the soak's operator presses it.
                self.plant("POST", "/safety", {"estop_healthy": True, "door_closed": True})
                self.plant("POST", "/safety", {"reset_button": True})
                time.sleep(0.3)
                self.plant("POST", "/safety", {"reset_button": False})
                time.sleep(1.0)
            if state == "Stopped":
                self.take_away_flagged()
                boxes = (status.get("cycle") or {}).get("boxes") or {}
                if boxes and not boxes.get("free"):  # items not placed used boxes too: a new set
                    self.quietly("boxes", "exchange", "--note", "shipped by the test's operator")
            command = REST_COMMAND.get(state)
            if command is None:  # an acting state on its way
                time.sleep(0.5)
                continue
            self.quietly(command, "--timeout", "60")

    def take_away_flagged(self) -> None:
        """Items the ledger flags: everything on the belt and in the pads is taken off by
        hand (the next items are fed anew) and each flagged item resolved as rejected."""
        flagged = [item for item, state in ledger_items(self.ledger) if state == "needs_attention"]
        if not flagged:
            return
        held = False
        for item in self.plant("GET", "/truth").get("items", []):
            if item["state"] in ("on_belt", "held"):
                self.plant("DELETE", f"/items/{item['id']}")
                held = held or item["state"] == "held"
        if held:  # the valves off, in Maintenance mode, as the soak's operator does
            self.quietly("mode", "maintenance")
            for pad in (1, 2, 3, 4):
                self.quietly("io", "--force", f"valve_{pad}=0")
            self.quietly("mode", "production")
        for item in flagged:
            self.quietly("resolve", item, "--outcome", "rejected", "--note", "taken off the belt by the test's operator")

    def quietly(self, *args: str) -> None:
        """A command whose refusal the next status shows."""
        subprocess.run([sys.executable, "-m", "cellctl", *args, "--socket", self.socket], cwd=REPO,
                       capture_output=True, timeout=120)

    def produce(self, target: int, timeout_s: float = 400.0) -> None:
        """Until ``target`` items are placed; leaves the belt empty (nothing more fed)."""
        deadline = time.monotonic() + timeout_s
        while self.placed() < target:
            assert time.monotonic() < deadline, f"{self.placed()} of {target} placed after {timeout_s:g} s"
            if self.up.status(self.socket)["state"] in REST_COMMAND:
                self.to_execute()
                continue
            # Items under way are the plant's (one taken off the belt is no longer one).
            under_way = sum(i["state"] in ("on_belt", "held") for i in self.plant("GET", "/truth").get("items", []))
            if under_way < 2 and self.placed() + under_way < target and self.feeder.step():
                self.fed += 1  # sim feed's rule: only once the belt has room at the entry
                continue
            time.sleep(0.5)


def broker_away_run(folder: Path, broker: Mosquitto, *, away_s: float = BROKER_AWAY_S, speed: float = SPEED,
                    items: int = ITEMS) -> dict:
    """Must-show 1 as a script: ``items`` items placed through ``sim up --mqtt``, in three batches.

    The broker stops once the peer has two ``placed`` events and stays away for at
    least ``away_s``; while it is away the first batch ends (at least one item placed), the daemon is SIGKILLed
    between two items (events waiting in the outbox), ``sim up --restart`` starts it
    again, the operator resets and starts, the second batch is placed; then the
    broker comes back and the last batch runs.  Returns what the test asserts and
    the bench reports (docs/plant.md)."""
    batch = items // 3
    # At least one item is placed while the broker is away, so events wait in the outbox at the SIGKILL.
    while_away = max(3, items - 2 * batch)
    peer = Subscriber(broker, "cellctl/+/+/events", folder / "sub.txt")
    time.sleep(0.3)  # its session exists before the first event
    began = time.monotonic()
    up = Up(folder / "state", "--speed", str(speed), "--mqtt", broker.url, "--cell-id", "cell-7", "--restart")
    run: dict = {"line": up.line}
    try:
        cell = up.cells()[0]
        socket, ledger = cell["socket"], Path(cell["ledger"])
        operator = Operator(up, cell)
        operator.to_execute()
        operator.produce(2)
        wait_until(lambda: sum(e["event"] == "placed" for e in peer.events()) >= 2, 60, "two placed at the peer")
        broker.stop()
        away_since = time.monotonic()
        operator.produce(while_away)
        wait_until(operator.between_items, 120, "the cycle between items")
        run["link_away"] = up.status(socket)["plant"]["mqtt"]
        run["status_text_away"] = up.cli(socket, "status")
        run["waiting_at_kill"] = outbox_ids(ledger)
        os.kill(cell["daemon_pid"], signal.SIGKILL)
        killed = time.monotonic()
        run["restarted"] = wait_until(lambda: (lambda c: c if c.get("restarts") == 1 else None)(
            json.loads((up.folder / "up.json").read_text())), 240, "sim up to restart the daemon")
        wait_until(lambda: up.status(socket), 120, "the restarted daemon's status")
        run["restart_s"] = time.monotonic() - killed
        operator.produce(items - batch)  # its recovery resets and starts the new daemon
        time.sleep(max(0.0, away_s - (time.monotonic() - away_since)))
        run["away_s"] = time.monotonic() - away_since
        run["waiting_at_return"] = len(outbox_ids(ledger))
        broker.start()
        back = time.monotonic()
        operator.produce(items)
        wait_until(lambda: not outbox_ids(ledger), 60, "the outbox to drain")
        run["events"] = peer.wait_for(lambda e: sum(x["event"] == "placed" for x in {y["id"]: y for y in e}.values())
                                      >= items, timeout_s=60)
        run["after_return_s"] = time.monotonic() - back
        run["link_after"] = up.status(socket)["plant"]["mqtt"]
        run["records"] = ledger_items(ledger)
        run["recoveries"] = operator.recoveries
        run["exit_code"] = up.stop()
        run["wall_s"] = time.monotonic() - began
    finally:
        peer.close()
        up.close()
    return run


@pytest.mark.timeout(1500)  # about 5 min on an idle machine; a loaded one aborts and retries
def test_every_item_is_placed_once_at_the_peer_through_a_broker_away_and_a_sigkill(broker, tmp_path):
    run = broker_away_run(tmp_path, broker, away_s=CI_BROKER_AWAY_S, items=CI_ITEMS)
    print(f"broker away {run['away_s']:.1f} s, {len(run['waiting_at_kill'])} events waiting at the SIGKILL, "
          f"{len(run['events'])} events at the peer ({len({e['id'] for e in run['events']})} unique), "
          f"{len(run['records'])} items recorded, recoveries {run['recoveries']}, {run['wall_s']:.0f} s")
    cell, link, events, records = run["line"], run["link_away"], run["events"], run["records"]
    assert (cell["cell"], cell["site"], cell["mqtt"], cell["restarts"]) == ("cell-7", "sim", broker.url, 0)
    # While the broker was away: cellctl status said so, events waited in the outbox.
    assert link["connected"] is False and link["outbox_waiting"] > 0, link
    assert link["last_error"] and broker.url in link["last_error"]["message"], link
    assert "NOT connected to " + broker.url in run["status_text_away"] and "plant last error" in run["status_text_away"]
    assert run["waiting_at_kill"], "nothing waited in the outbox at the SIGKILL"
    assert run["restarted"]["daemon_pid"] != cell["daemon_pid"]
    assert run["away_s"] >= CI_BROKER_AWAY_S
    assert run["link_after"]["connected"] is True and run["link_after"]["outbox_waiting"] == 0, run["link_after"]
    assert run["exit_code"] == 0
    unique = list({e["id"]: e for e in events}.values())
    # The peer saw each event at least once and, after dedup by id, in the cell's order.
    assert [e["seq"] for e in unique] == sorted(e["seq"] for e in unique)
    assert set(run["waiting_at_kill"]) <= {e["id"] for e in unique}  # they waited through the SIGKILL
    placed_items = [item for item, state in records if state == "placed"]
    assert len(placed_items) == CI_ITEMS, records
    placed_events = [e for e in unique if e["event"] == "placed"]
    assert [e["item"] for e in placed_events] == placed_items  # one each, in order, none missing
    assert all(e["box"] and e["box_set"] and (e["site"], e["cell"]) == ("sim", "cell-7") for e in placed_events)
    for item, state in records:  # each item's own events: recorded first; placed ones exactly recorded, placed
        own = [e["event"] for e in unique if e["item"] == item]
        assert own[0] == "recorded" and (own == ["recorded", "placed"] if state == "placed" else "placed" not in own), \
            (item, state, own)


@pytest.mark.skipif(isinstance(node_parts.ensure(), str), reason=str(node_parts.ensure()))
def test_three_cells_on_one_broker_in_plant_status(broker, tmp_path):
    nodeset, modules = node_parts.ensure()
    config = cell_file(tmp_path, opcua={"nodeset": str(nodeset)})  # the nodeset for the daemons' opcua:
    port = free_port()
    up = Up(tmp_path / "state", "--config", str(config), "--cells", "3", "--mqtt", broker.url,
            "--opcua", f"opc.tcp://127.0.0.1:{port}/cellctl/", "--site", "hall-2")
    try:
        cells = up.cells()
        assert [c["cell"] for c in cells] == ["cell-1", "cell-2", "cell-3"]
        assert [c["opcua"] for c in cells] == [f"opc.tcp://127.0.0.1:{port + k}/cellctl/" for k in range(3)]
        assert len({c["socket"] for c in cells} | {c["ledger"] for c in cells} | {c["cameras"] for c in cells}) == 9
        up.cli(cells[1]["socket"], "reset", "--timeout", "60")
        up.cli(cells[2]["socket"], "reset", "--timeout", "60")
        up.cli(cells[2]["socket"], "start", "--timeout", "60")
        expected = {c["cell"]: up.status(c["socket"])["state"] for c in cells}
        assert expected == {"cell-1": "Stopped", "cell-2": "Idle", "cell-3": "Execute"}

        def plant() -> dict:
            done = subprocess.run([sys.executable, "-m", "cellctl", "plant", "status", "--broker", broker.url,
                                   "--json"], cwd=REPO, capture_output=True, text=True, timeout=60)
            assert done.returncode == 0, done.stderr
            return {c["cell"]: c for c in map(json.loads, done.stdout.splitlines())}

        seen = wait_until(lambda: (lambda p: p if {k: v["state"].get("state") for k, v in p.items()} == expected
                                   else None)(plant()), 30, "the plant view to match the cells")
        text = subprocess.run([sys.executable, "-m", "cellctl", "plant", "status", "--broker", broker.url],
                              cwd=REPO, capture_output=True, text=True, timeout=60,
                              env={**os.environ, "COLUMNS": "200"}).stdout
        status = up.status(cells[2]["socket"])
        opc = subprocess.run(["node", str(node_parts.CLIENT), cells[2]["opcua"], "cell-3"], capture_output=True,
                             text=True, timeout=120, env={**os.environ, "NODE_PATH": str(modules)})
        assert up.stop() == 0
        after = plant()
    finally:
        up.close()
    assert {(c["site"], c["status"]) for c in seen.values()} == {("hall-2", "online")}
    assert "3 cell(s) on " + broker.url in text
    for name, state in expected.items():
        assert any(name in line and state in line for line in text.splitlines()), text
    assert status["plant"]["mqtt"]["connected"] and status["plant"]["opcua"]["problem"] == "", status["plant"]
    assert opc.returncode == 0, opc.stderr[-2000:]
    packml = json.loads([line for line in opc.stdout.splitlines() if line.startswith("{")][-1])
    assert packml["state_current"] == status["state_current"] == 6
    assert "BadUserAccessDenied" in packml["stop_call"]
    assert {c["status"] for c in after.values()} == {"offline"}  # each said so at its controlled stop
