"""Crash safety of the ledger: the daemon hosting the whole cell is
SIGKILLed at every write point of the ledger in turn.

"A test kills the daemon (SIGKILL) at every write point of the ledger in
turn; after each restart ``PRAGMA integrity_check`` is ok, and every item is
present exactly once, in a state that tells the operator what happened."

One ``cellctl sim serve`` (K× real time) for the module; per round a daemon
subprocess (``cellctl daemon --config cell.daemon.yaml``) with the ledger's
kill hook (``CELLCTL_LEDGER_KILL_AT=METHOD[/STEP]:before|after``, the daemon run
under tests/cellctl/ledger/kill_hook.py): Reset, Start, one item fed at the entry; the daemon
dies at the FIRST write of that kind (returncode -9).  Then it is restarted
(its start-up runs ``recover()``) and the ledger file is read: integrity,
the items, their states.  The operator then takes whatever the kill left on
the belt or in the pads away (``DELETE /items/<id>``); the next round resets
the machine.  The restart is the next round's daemon: it already carries the
next round's hook, which fires only after Start (not when the next point is
a start-up write, nor when the kill left an item under the model camera: the
restart's background photo shows it) -- one daemon start less per round.
All rounds run in the module fixture (:class:`Campaign`), before the tests
assert on their round: a restart outlives its round, and the suite's leak
check allows no process to outlive a test.

The exhaustive run (every write N = 1..W of an item's life, before and after
COMMIT) is ``bench/ledger_crash.py``, results in docs/reliability.md
"Ledger crash safety"; it reuses :class:`CrashCell` from here.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import pytest

from cellctl.daemon.client import ControlClient
from cellctl.errors import CellError
from cellctl.ledger import Ledger
from sim_backends.harness.processes import die_with_parent
from tests.cellctl.daemon.conftest import NotifyListener

REPO = Path(__file__).resolve().parents[3]
PYTHON = sys.executable
# At 4x a poll of the photo-eye that a stalled simulator answers late misses a
# passing item, and a belt index overshoots past the pick station (seen at load 17).
PLANT_SPEED = 2.0
START_TIMEOUT_S = 90.0
# Real seconds from Start to the daemon's death at the last write point of an
# item's life (placed), on the loaded 2-core CI machine at PLANT_SPEED.
ROUND_TIMEOUT_S = 120.0
# The servo link's garbage report lasts heartbeat_timeout_s (2 s in a run config,
# sim_backends.harness.configs.RELAXED_TIMEOUTS), then a Reset can go through.
GARBAGE_HOLD_S = 2.5
# Real seconds from the feed to the arrival record (250 mm of belt: ~1 s at K = 2).
ARRIVAL_TIMEOUT_S = 30.0
# Cloth No.1 of Table 1 at the entry, just upstream of the model station's
# photo-eye (y = -900 mm): a short feed, and the cloth every run recognises.
FEED = {"cloth": 0, "x_mm": -700.0, "y_mm": -1150.0, "theta_deg": 0.0}
FINAL = ("placed", "rejected")
# Downstream of this line (world y, mm) an item on the belt is out of the model
# camera's view: the image's 960 rows span ±428 mm of y about the model station
# (y = -900; f = 1010 px at 900 mm, config/cameras.yaml), plus half an item.
MODEL_CAMERA_VIEW_END_Y_MM = -250.0
# The whole campaign runs in the first test's setup (the module fixture).
pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]
MAX_RETRIES = 2
#: The writes of a daemon's own start-up (Ledger.open, CellController.start).
START_UP = ("migrate", "session_start", "recover")
LEFT_IN_THE_CELL = ("on_belt", "held", "fallen")


@dataclass(frozen=True)
class KillPoint:
    """A write point: the K-th write by ``method`` (and ``step``), before or after COMMIT."""

    method: str
    step: str | None = None
    when: str = "before"
    occurrence: int = 1
    #: The item's ``attention_step`` after the restart (None: no item, or it was final).
    attention: str | None = None
    #: "placed" when the write that completes the item was committed.
    final: str | None = None

    @property
    def spec(self) -> str:
        """The value of ``CELLCTL_LEDGER_KILL_AT``."""
        name = self.method + (f"/{self.step}" if self.step else "")
        return f"{name}{f'#{self.occurrence}' if self.occurrence > 1 else ''}:{self.when}"

    @property
    def needs_item(self) -> bool:
        return self.method not in (*START_UP, "record_transition")

    @property
    def arrival_uncommitted(self) -> bool:
        """Killed before the arrival's COMMIT: the item blocks the arrival beam, unrecorded."""
        return self.method == "add_item" and self.when == "before"


@dataclass
class RoundResult:
    number: int
    point: str
    returncode: int | None
    killed_at: dict[str, Any] | None
    writes_before_kill: int
    integrity: str
    items_before: int
    items_after: int
    new_items: list[dict[str, Any]] = field(default_factory=list)
    plant_left: list[dict[str, Any]] = field(default_factory=list)
    restart_state: str = ""
    real_s: float = 0.0
    error: str = ""
    #: Items fed in this round (more than one after a retry).
    fed: int = 0
    #: Why the cycle aborted before the kill point, per retry.
    retries: list[str] = field(default_factory=list)
    #: With ``resume``: "" when the restarted daemon recorded and finished the round's items, else why not.
    resumed: str = ""
    #: Real seconds from the round's start: killed daemon READY, Reset+Start+feed, dead, restart READY, stopped.
    phases_s: dict[str, float] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class DaemonRun:
    """One ``cellctl daemon`` subprocess on the cell's files, with or without the hook."""

    def __init__(self, cell: "CrashCell", name: str, *, kill_at: str | None = None,
                 trace: Path | None = None, ledger: Path | None = None) -> None:
        self.cell = cell
        self.kill_at, self.trace = kill_at, trace
        self.ledger = ledger or cell.ledger_path
        self.log_path = cell.folder / f"{name}.log"
        self.notify = NotifyListener(cell.socket_folder / f"{name}.notify")
        env = {k: v for k, v in os.environ.items() if not k.startswith(("CELLCTL_", "WATCHDOG_"))}
        env.update(NOTIFY_SOCKET=str(self.notify.path), PYTHONUNBUFFERED="1")
        if kill_at or trace:
            env["CELLCTL_TEST_HOOKS"] = "1"
        if kill_at:
            env["CELLCTL_LEDGER_KILL_AT"] = kill_at
        if trace:
            env["CELLCTL_LEDGER_TRACE"] = str(trace)
        self._log = open(self.log_path, "wb")
        under_hook = ["-m", "tests.cellctl.ledger.kill_hook"] if kill_at or trace else []
        self.process = subprocess.Popen(
            [PYTHON, *under_hook, "-m", "cellctl", "daemon", "--config", str(cell.config_path),
             "--socket", str(cell.socket_path), "--audit", str(cell.folder / "audit.jsonl"),
             "--ledger", str(self.ledger), "--plant-speed", repr(cell.speed), "--period", "0.02"],
            cwd=REPO, env=env, stdout=self._log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
            preexec_fn=die_with_parent,  # a killed test run leaves no daemon behind
        )

    def wait_ready(self, timeout_s: float = START_TIMEOUT_S) -> bool:
        """True once READY=1; False when the process ended first."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if any(f.get("READY") == "1" for _, f in self.notify.snapshot()):
                return True
            if self.process.poll() is not None:
                return False
            time.sleep(0.05)
        raise AssertionError(f"daemon neither ready nor dead within {timeout_s:g} s:\n{self.log_tail()}")

    def wait_exit(self, timeout_s: float) -> int | None:
        try:
            return self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            return None

    def client(self) -> ControlClient:
        return ControlClient(self.cell.socket_path, timeout_s=10.0)

    def log_tail(self, lines: int = 30) -> str:
        self._log.flush()
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])

    def close(self, sig: int = signal.SIGTERM, timeout_s: float = 30.0) -> int | None:
        if self.process.poll() is None:
            self.process.send_signal(sig)
            try:
                self.process.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(10)
        self._log.close()
        self.notify.close()
        return self.process.returncode


class CrashCell:
    """One ``cellctl sim serve`` and the kill rounds of daemons against it."""

    def __init__(self, folder: Path, speed: float = PLANT_SPEED) -> None:
        from sim_backends.harness.configs import daemon_config, run_config
        from sim_backends.harness.processes import SimProcess
        from sim_backends.run import RunOptions

        self.folder = folder
        self.speed = speed
        # AF_UNIX paths are short (108 bytes): the sockets get a folder of their own.
        self.socket_folder = Path(tempfile.mkdtemp(prefix="cellctl-crash-"))
        self.socket_path = self.socket_folder / "control.sock"
        run_path = run_config(RunOptions(config=REPO / "config" / "cell.sim.yaml", speed=speed), folder)
        self.sim = SimProcess(run_path, speed, folder / "sim-serve.log")
        try:
            self.config_path = daemon_config(run_path, self.sim.urls, folder)
        except BaseException:
            self.close()
            raise
        self.ledger_path = folder / "ledger.sqlite3"
        self.rounds = 0
        self.fed: list[str] = []
        #: Why a Reset had to be tried again (see :meth:`production`), all rounds.
        self.reset_retries: list[str] = []
        #: The restart of the last round, already carrying the next round's hook.
        self._next: DaemonRun | None = None

    def close(self) -> None:
        if self._next is not None:
            self._next.close()
            self._next = None
        self.sim.close()
        shutil.rmtree(self.socket_folder, ignore_errors=True)

    # -- the operator ------------------------------------------------------------

    def production(self, daemon: DaemonRun, timeout_s: float = 60.0) -> None:
        """Reset and Start (Start is refused until the air pressure is stable).

        A Reset that aborts is cleared and tried once more, as the operator
        would: after a SIGKILL the servo link's pty may still hold the tail of
        a frame the killed daemon had begun to read, and the restarted
        daemon's first Reset then aborts with "garbage on the bus" (when that
        sticks, :meth:`round` restarts the daemon)."""
        with daemon.client() as client:
            for attempt in (1, 2):
                state = client.call({"cmd": "status"})["status"]["state"]
                if state == "Execute":
                    return
                if state == "Aborted":
                    client.wait(client.call({"cmd": "clear"})["serial"], 30.0)
                reply = client.call({"cmd": "reset"})
                outcome = client.wait(reply["serial"], 30.0)
                if outcome.get("outcome") == "done":
                    break
                if attempt == 2 or daemon.process.poll() is not None:
                    raise CellError(f"reset: {outcome}")
                self.reset_retries.append(str(outcome.get("reason", outcome)))
                # The link reports garbage for heartbeat_timeout_s after it saw it
                # (drivers/servo/canopen_link.py _health_error): let that pass first.
                time.sleep(GARBAGE_HOLD_S)
                settle = time.monotonic() + 10.0
                while client.call({"cmd": "status"})["status"]["state"] != "Aborted":  # Aborting completes
                    if time.monotonic() > settle:
                        raise CellError(f"reset: {outcome}")
                    time.sleep(0.1)
            deadline = time.monotonic() + timeout_s
            while True:
                reply = client.request({"cmd": "start"})
                if reply.get("ok"):
                    break
                if time.monotonic() > deadline:
                    raise CellError(f"start refused for {timeout_s:g} s: {reply.get('error')}")
                time.sleep(0.2)
            outcome = client.wait(reply["serial"], 30.0)
            if outcome.get("outcome") != "done":
                raise CellError(f"start: {outcome}")

    def feed(self) -> str:
        item_id = f"crash-{len(self.fed) + 1:03d}"
        self.sim.post("/items", {**FEED, "id": item_id})
        self.fed.append(item_id)
        return item_id

    def clean_plant(self) -> list[dict[str, Any]]:
        """Take every item the kill left on the belt, in the pads or on the floor away."""
        left = [{"id": i["id"], "state": i["state"], "y_mm": round(i["y_mm"], 1)} for i in self.sim.truth()["items"]
                if i["state"] in LEFT_IN_THE_CELL]
        for item in left:
            self.sim.delete(f"/items/{item['id']}")
        return left

    # -- a round -------------------------------------------------------------------

    def round(self, kill_at: str, *, feed: bool | Callable[[DaemonRun], None], ledger: Path | None = None,
              timeout_s: float = ROUND_TIMEOUT_S, next_kill_at: str | None = None,
              resume: bool = False, max_retries: int = MAX_RETRIES) -> RoundResult:
        """Kill at ``kill_at``, restart without the hook, read the ledger, clean up.

        ``resume`` (a kill before the arrival's COMMIT): after the checks the
        operator starts the restarted daemon again, and the round waits until
        the items fed in it are recorded and final -- the cycle must record the
        item that already blocks the arrival beam (its edge came while the
        daemon was dead), once.  ``records``/``new_items`` are then read again.

        ``feed``: put one item on the belt after Start, or a callable that feeds.
        ``next_kill_at`` (the next round's point; never one of the start-up writes
        -- migrate, session_start, recover -- which the restart itself makes):
        the restart already carries the next round's hook, and stays running
        (Stopped) for that round.  Its start-up -- session row, ``recover()``
        -- is the same as without the hook (the hook fires only at the next
        round's point, which lies after Start), and a round saves a daemon
        start and stop on the shared machine -- unless the kill left an item in
        the model camera's view, which the restart's background photo shows.
        A cycle that aborts before the kill point for a reason of its own (a
        servo stall on the loaded machine: following error) leaves its item
        needs_attention; the round takes it away, clears, starts again and
        feeds another item, at most ``max_retries`` times."""
        self.rounds += 1
        number = self.rounds
        ledger = ledger or self.ledger_path
        started = time.monotonic()
        phases: dict[str, float] = {}
        before = _item_ids(ledger)
        trace = self._trace_path(number)
        error = ""
        retries: list[str] = []
        fed_at_start = len(self.fed)
        daemon, self._next = self._next, None
        if daemon is not None and (daemon.kill_at, daemon.ledger) != (kill_at, ledger):
            daemon.close()  # prepared for another round (a test run on its own)
            daemon = None
        if daemon is None:
            daemon = DaemonRun(self, f"round-{number:03d}-killed", kill_at=kill_at, trace=trace, ledger=ledger)
        try:
            ready = daemon.wait_ready()
            phases["start"] = time.monotonic() - started
            deadline = time.monotonic() + timeout_s
            restarted = False
            while ready:
                try:
                    self.production(daemon)
                    if callable(feed):
                        feed(daemon)
                    elif feed:
                        self.feed()
                except (CellError, OSError) as err:  # the kill may land during Reset/Start
                    if daemon.wait_exit(10.0) is not None:
                        break
                    if restarted or "garbage on the bus" not in str(err):
                        error = f"production: {err}"
                        break
                    # The servo link keeps failing on the tail of a frame the killed daemon
                    # left in the pty (Clear + Reset did not help): the operator restarts
                    # the service.  Same hook: the new process counts its writes afresh.
                    self.reset_retries.append(f"daemon restarted: {err}")
                    daemon.close()
                    daemon = DaemonRun(self, f"round-{number:03d}-again", kill_at=daemon.kill_at,
                                       trace=daemon.trace, ledger=ledger)
                    restarted = True
                    ready = daemon.wait_ready()
                    continue
                phases.setdefault("production", time.monotonic() - started - phases["start"])
                missed = self._watch(daemon, deadline, ledger, len(self.fed) - fed_at_start, before)
                if missed is None or len(retries) >= max_retries:
                    if missed is not None:
                        error = f"kill point not reached, {len(retries) + 1} times: {missed}"
                    break
                retries.append(missed)
                self.clean_plant()
            if daemon.process.poll() is None and not error:
                error = f"not killed within {timeout_s:g} s (kill point never reached)"
        finally:
            tail = daemon.log_tail() if error else ""
            # A daemon the hook did not kill is no result: its returncode is not reported.
            code = daemon.close() if daemon.process.poll() is None else daemon.close()
            if error:
                code = None
        phases["killed"] = time.monotonic() - started
        writes = _trace(daemon.trace) if daemon.trace else []
        chained = next_kill_at is not None and not resume
        resumed = ""
        restart = DaemonRun(self, f"round-{number:03d}-restart", ledger=ledger,
                            **({"kill_at": next_kill_at, "trace": self._trace_path(number + 1)} if chained else {}))
        keep = False
        try:
            if not restart.wait_ready():
                raise AssertionError(f"the restart after {kill_at} failed:\n{restart.log_tail()}")
            phases["restarted"] = time.monotonic() - started
            with restart.client() as client:
                state = client.call({"cmd": "status"})["status"]["state"]
            integrity = integrity_check(ledger)
            records = _items(ledger)
            if resume and integrity == "ok":
                resumed = self._resume(restart, ledger, before, len(self.fed) - fed_at_start, timeout_s)
                integrity = integrity_check(ledger)
                records = _items(ledger)
            left = self.clean_plant()
            # The restart took its background photo of the belt with whatever the kill
            # left under the model camera (CellController.start): the next round gets a
            # daemon started on the cleaned belt instead.
            keep = chained and not any(i["state"] == "on_belt" and i["y_mm"] < MODEL_CAMERA_VIEW_END_Y_MM
                                       for i in left)
        finally:
            if keep:
                self._next = restart
            else:
                restart.close()
        phases["stopped"] = time.monotonic() - started
        new = [r for r in records if r["item_id"] not in before]
        return RoundResult(
            number=number, point=kill_at, returncode=code, killed_at=writes[-1] if writes else None,
            writes_before_kill=len(writes), integrity=integrity, items_before=len(before),
            items_after=len(records), new_items=new, plant_left=left, restart_state=state,
            real_s=round(time.monotonic() - started, 1), error=error + (f"\n{tail}" if tail else ""),
            fed=len(self.fed) - fed_at_start, retries=retries, phases_s={k: round(v, 1) for k, v in phases.items()},
            resumed=resumed,
        )

    def _resume(self, daemon: DaemonRun, ledger: Path, before: set[str], fed: int, timeout_s: float) -> str:
        """Start the restarted daemon; "" once the round's ``fed`` items are recorded and final, else why not."""
        try:
            self.production(daemon)
        except (CellError, OSError) as err:
            return f"production after the restart: {err}"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and daemon.process.poll() is None:
            records = [r for r in _items(ledger) if r["item_id"] not in before]
            if len(records) >= fed and all(r["state"] in (*FINAL, "needs_attention") for r in records):
                return ""
            time.sleep(0.5)
        return f"the fed item(s) not recorded and final within {timeout_s:g} s after the restart"

    def _trace_path(self, number: int) -> Path:
        return self.folder / f"round-{number:03d}.trace.jsonl"

    def _watch(self, daemon: DaemonRun, deadline: float, ledger: Path, fed: int, before: set[str]) -> str | None:
        """Until the daemon dies (None), or the deadline (None), or the kill point is
        missed: the machine aborted (the cycle's own error) or every item fed in
        this round already ended (rejected, or flagged by the cycle) -- the reason."""
        fed_at = time.monotonic()
        while time.monotonic() < deadline:
            if daemon.wait_exit(0.5) is not None:
                return None
            try:
                with daemon.client() as client:
                    status = client.call({"cmd": "status"})["status"]
            except (CellError, OSError):
                continue  # dying, or busy
            if status.get("state") == "Aborted":
                return "aborted: " + str((status.get("cycle") or {}).get("last_error") or "")
            if fed:
                records = [r for r in _items(ledger) if r["item_id"] not in before]
                if not records and time.monotonic() - fed_at > ARRIVAL_TIMEOUT_S:
                    # A simulator that stalls longer than the item blocks the beam
                    # hides its edge from the polls: the item rides on unseen.
                    return f"the item did not arrive within {ARRIVAL_TIMEOUT_S:g} s"
                if len(records) == fed and all(r["state"] in (*FINAL, "needs_attention") for r in records):
                    if daemon.wait_exit(1.0) is not None:  # a kill at the very write that ended it
                        return None
                    last = records[-1]
                    why = last["reject_reason"] or (last["attention"] or {}).get("reason") or ""
                    return f"the item ended {last['state']} before the kill point: {why}"
        return None


def integrity_check(path: Path) -> str:
    """``PRAGMA integrity_check`` on a read-only connection (the daemon may hold the file)."""
    db = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    try:
        rows = db.execute("PRAGMA integrity_check").fetchall()
    finally:
        db.close()
    return "ok" if rows == [("ok",)] else "; ".join(str(r[0]) for r in rows)


def _items(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    with Ledger.open(path, readonly=True) as book:
        return book.items_as_dicts()


def _item_ids(path: Path) -> set[str]:
    return {r["item_id"] for r in _items(path)} if path.exists() else set()


def _trace(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


# -- the make-test version: the first write of each kind -------------------------------

P = KillPoint
POINTS = [
    # Start-up: the ledger's own writes before any item.
    P("session_start"),
    P("recover"),
    P("recover", when="after"),
    # The machine's transitions (Resetting, committed from the recorder's thread).
    P("record_transition"),
    # One item's life (cellctl/supervisor/cycle.py).
    P("add_item"),
    P("add_item", when="after", attention="arrived"),
    P("begin_step", "model", attention="arrived"),
    P("begin_step", "model", when="after", attention="model"),
    P("record_model", attention="model"),
    P("end_step", "model", attention="model"),
    P("begin_step", "index", attention="modelled"),
    P("end_step", "index", attention="index"),
    P("begin_step", "recognize", attention="recognize"),
    P("record_recognition", attention="recognize"),
    P("end_step", "recognize", attention="recognize"),
    P("begin_step", "pick", attention="recognize"),
    P("begin_step", "pick", when="after", attention="pick"),
    P("end_step", "pick", attention="pick"),
    P("begin_step", "place", attention="held"),
    P("begin_step", "place", when="after", attention="place"),
    P("end_step", "place", attention="place"),
    P("end_step", "place", when="after", final="placed"),
]


@dataclass
class Campaign:
    """Every selected round, run in the order of POINTS by one module fixture (a
    restart stays up for the next round, so nothing may outlive a test: the
    rounds all run, and the simulator closes, before the first assertion)."""

    folder: Path
    results: dict[str, RoundResult | BaseException] = field(default_factory=dict)
    #: Items fed in all rounds up to this one.
    fed_total: dict[str, int] = field(default_factory=dict)

    def result(self, spec: str) -> RoundResult:
        outcome = self.results[spec]
        if isinstance(outcome, BaseException):
            raise AssertionError(f"round {spec} did not complete: {type(outcome).__name__}: {outcome}") from outcome
        return outcome


def _selected(request, name: str) -> bool:
    return any(item.module is request.module and item.originalname == name for item in request.session.items)


@pytest.fixture(scope="module")
def campaign(tmp_path_factory, request):
    chosen = {item.callspec.params["point"] for item in request.session.items
              if getattr(item, "module", None) is request.module and hasattr(item, "callspec") and "point" in item.callspec.params}
    points = [p for p in POINTS if p in chosen]
    done = Campaign(tmp_path_factory.mktemp("ledger-crash"))
    cell = CrashCell(done.folder)
    try:
        if _selected(request, "test_a_fresh_ledger_killed_in_its_first_migration_opens_again"):
            try:
                done.results["migrate:before"] = cell.round("migrate:before", feed=False,
                                                            ledger=done.folder / "fresh.sqlite3")
            except Exception as err:  # reported by its test
                done.results["migrate:before"] = err
        for index, point in enumerate(points):
            following = points[index + 1] if index + 1 < len(points) else None
            if following is not None and following.method in START_UP:
                following = None  # the restart itself would die there
            try:
                result = cell.round(point.spec, feed=point.needs_item, resume=point.arrival_uncommitted,
                                    next_kill_at=following.spec if following is not None else None)
            except Exception as err:
                done.results[point.spec] = err
                continue
            done.results[point.spec] = result
            done.fed_total[point.spec] = len(cell.fed)
    finally:
        cell.close()
        (done.folder / "campaign.json").write_text(json.dumps(
            {spec: r.as_dict() if isinstance(r, RoundResult) else repr(r) for spec, r in done.results.items()},
            indent=1))
    return done


def test_a_fresh_ledger_killed_in_its_first_migration_opens_again(campaign):
    result = campaign.result("migrate:before")
    assert result.returncode == -signal.SIGKILL, result.error
    assert result.killed_at["method"] == "migrate" and result.writes_before_kill == 1
    assert result.integrity == "ok" and result.items_after == 0
    with Ledger.open(campaign.folder / "fresh.sqlite3", readonly=True) as book:  # the restart migrated it
        assert book.schema_version >= 1 and book.transitions() == []


@pytest.mark.parametrize("point", POINTS, ids=[p.spec for p in POINTS])
def test_sigkill_at_a_write_point_then_restart(campaign, point):
    result = campaign.result(point.spec)
    assert result.returncode == -signal.SIGKILL, f"{point.spec}: {result.error}"
    killed = result.killed_at
    assert (killed["method"], killed["step"]) == (point.method, point.step), killed
    assert result.integrity == "ok"
    assert result.restart_state == "Stopped"  # the restarted daemon waits for the operator
    # Every item fed so far is in the ledger exactly once (ids are its primary key:
    # a duplicate would be a second record, so count them) -- also the one killed
    # before its arrival's COMMIT: the restarted cycle records it from the blocked beam.
    assert result.items_after == campaign.fed_total[point.spec]
    assert result.fed == (1 + len(result.retries)) * point.needs_item
    assert len(result.new_items) == result.fed, result.new_items
    for earlier in result.new_items[:len(result.retries)]:  # ended by the cycle itself before the kill
        assert earlier["state"] in FINAL or earlier["attention"]["reason"], earlier
    if not point.needs_item:
        return
    item = result.new_items[-1]
    assert item["current_step"] is None  # recover() left nothing mid-step
    if point.arrival_uncommitted:
        assert result.resumed == "", result.resumed
        assert item["state"] in (*FINAL, "needs_attention"), item
        # The restarted cell cuts the model against the saved empty-belt background,
        # not a photo with this item in view (CellController._belt_background).
        assert item["state"] == "placed", item
        return
    if point.final:
        assert item["state"] == point.final and item["attention"] is None
        return
    assert item["state"] == "needs_attention", item
    attention = item["attention"]
    assert attention["step"] == point.attention, attention
    assert attention["reason"].startswith("controller restarted"), attention
    assert attention["check"], attention
