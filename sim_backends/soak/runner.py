"""``cellctl sim soak``: the whole simulated cell under a fault campaign.

Processes: ``cellctl sim serve`` (the plant and every simulated device,
:class:`sim_backends.harness.processes.SimProcess`) and ``cellctl daemon``
(:class:`~sim_backends.harness.processes.DaemonProcess`) on a copy of the
config that points every driver at the simulator (Modbus TCP, SLCAN on a pty,
the frame server over HTTP), ``--plant-speed K`` as the simulator's K.  This
process is the world around the cell, in ONE thread (no shared state with
either process but the sockets and the ledger file, read-only):

* the feeder puts the items on the belt one at a time (as
  :class:`sim_backends.harness.feeder.Feeder`: the next when the previous has left the
  section before the pick station; each slips a little after its model photo;
  every ``wrong_every``-th item is swapped for another cloth, to be rejected);
* the fault scheduler (:mod:`sim_backends.harness.faults`) injects the plan of :mod:`sim_backends.soak.schedule`
  one fault at a time at its moment (plant faults over ``POST /faults``;
  operator Hold/Unhold and Stop over the control socket; SIGKILL of the
  daemon and its restart) and records what the machine did next;
* the operator (:mod:`sim_backends.harness.operator`) polls ``status`` and, when the machine rests outside Execute
  with no injected fault still explaining it, reads the ``attention`` list,
  logs it, and acts: reset button after an abort (the interlock trip
  latches), the item taken off the pads or the belt (``DELETE /items/<id>``)
  when the ledger flags it, outputs forced off in Manual mode, Production,
  Reset, Start.
* optional workaround (``refeed_unseen``, off; counted as
  ``operator_refed_unseen_arrivals``): the operator puts an unrecorded item
  left in the arrival beam back at the entry -- not needed while the cycle
  records an item already in the beam (kept to compare with that rule off);
* box sets: the plant has 12 boxes, so every 12 items the operator ships the
  boxes: a controlled stop of the daemon, the boxed items taken out of the
  plant, a new daemon on a new ledger file (``ledger-NN.sqlite3``) -- a
  restart per box set also exercises recovery; ``cellctl boxes exchange`` is
  the operator's way on a running daemon.  Figures are over all box sets.

``report.json`` in the output folder is rewritten every few seconds (nothing
is lost on Ctrl-C) and holds the summary, every fault with its outcome, the
operator's log (with what ``status`` said) and every item.
"""

from __future__ import annotations

import json
import math
import signal
import tempfile
import threading
import time
import urllib.error
from collections import deque
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any, Callable

import numpy as np

from cellctl.errors import CellError, ConfigError
from cellctl.logs import get_logger
from sim_backends.harness.configs import daemon_config, run_config
from sim_backends.harness.feeder import CLOTHS, ENTRY_Y_MM, FEED_CLEAR_Y_MM
from sim_backends.harness.processes import DaemonProcess, SimProcess
from sim_backends.harness.faults import ActiveFault, FaultInjector
from sim_backends.harness.operator import Operator
from sim_backends.harness.report import FINAL, plant_box_index, read_ledger
from sim_backends.run import RunOptions
from sim_backends.soak.accounting import summarize
from sim_backends.soak.profiles import Profile, get_profile
from sim_backends.soak.schedule import plan_faults

log = get_logger("sim.soak")

BOX_SET = 12  # the plant's rack (sim_backends.plant.items.BOX_COUNT)


@dataclass
class SoakOptions:
    profile: str = "ci"
    items: int | None = None
    seed: int = 0
    speed: float | None = None
    out: Path | None = None
    config: Path = Path("config/cell.sim.yaml")
    timeout_s: float | None = None  # real seconds; default from N and K
    #: Real seconds the machine may rest outside Execute after a fault before the operator acts.
    operator_patience_s: float = 4.0
    slip_mm: float = 15.0
    slip_deg: float = 8.0
    #: cycle.arm_speed_fraction of the run's config (as sim run's 0.5: at full speed a
    #: stalled servo cycle on a loaded machine trips the following error, 0x8611).
    speed_fraction: float = 0.5
    #: The operator puts an unrecorded item left in the arrival beam back at the entry
    #: (a workaround, off: the cycle records an item already in the beam).
    refeed_unseen: bool = False
    #: Real-time belt speed cap, mm/s (see :meth:`Soak._adapt_config`).
    belt_real_mm_s: float = 375.0
    #: Plant seconds of Execute after a fault ended before it counts as absorbed/recovered.
    settle_plant_s: float = 12.0
    #: An operator intervention within this many plant seconds after a fault was
    #: settled is that fault's late consequence (e.g. a drive fault seen at the next move).
    late_plant_s: float = 30.0


# -- the soak ------------------------------------------------------------------------


@dataclass
class Fed:
    number: int
    plant_id: str
    cloth: int
    shift: int
    expected: str
    slipped: bool = False


class Soak(FaultInjector, Operator):
    """The soak: feeding, the fault plan (:class:`~sim_backends.harness.faults.FaultInjector`) and the
    operator (:class:`~sim_backends.harness.operator.Operator`) around one simulator and its daemons."""

    def __init__(self, options: SoakOptions, progress: Callable[[str], None] | None = None) -> None:
        profile = get_profile(options.profile)
        if options.items is not None:
            if options.items < 1:
                raise ConfigError(f"--items must be at least 1, got {options.items}")
            profile = profile.scaled(options.items)
        self.profile: Profile = profile
        self.options = options
        self.speed = float(options.speed or profile.speed)
        if not (math.isfinite(self.speed) and self.speed > 0):
            raise ConfigError(f"--speed must be a positive number, got {options.speed}")
        self.say = progress or (lambda text: None)
        self.folder = Path(options.out) if options.out else Path(tempfile.mkdtemp(prefix="cellctl-sim-soak-"))
        self.plan = plan_faults(profile, options.seed)
        self.rng = np.random.default_rng([options.seed, 11])
        self.fed: list[Fed] = []
        self.faults: list[dict[str, Any]] = []
        self.operator_log: list[dict[str, Any]] = []
        self.shift = 0
        self.shipped: dict[str, int] = {}  # plant id -> plant box index when its box set was shipped
        self.sim: SimProcess | None = None
        self.daemon: DaemonProcess | None = None
        self.daemon_number = 0
        self.daemon_restarts = 0
        self.box_changes = 0
        self.interventions = 0
        self.spontaneous = 0
        self.refed = 0
        self.last_settled: tuple[dict[str, Any], float] | None = None
        self.active: ActiveFault | None = None
        self.next_fault = 0
        self.records: list[Any] = []
        #: ledger item id -> plant item id (see :meth:`match_arrivals`)
        self.match: dict[str, str] = {}
        #: (wall time, {plant id: (state, y_mm)}) of the last polls, to match late-seen arrivals
        self.track: deque[tuple[float, dict[str, tuple[str, float]]]] = deque(maxlen=600)
        self.extra_records = 0
        self.unmatched: set[str] = set()
        self.settle_since: float | None = None
        self.truth: dict[str, Any] = {}
        self.status: dict[str, Any] | None = None
        self.error = ""
        self.started_real = time.monotonic()
        self.t0_plant = 0.0
        self.last_final_plant = 0.0
        self.finals_reported: set[str] = set()
        self._last_write = 0.0
        self._pending_feed: dict[str, Any] | None = None

    # -- paths and shortcuts -----------------------------------------------------

    def ledger_path(self, shift: int | None = None) -> Path:
        return self.folder / f"ledger-{self.shift if shift is None else shift:02d}.sqlite3"

    def plant_s(self) -> float:
        return float(self.truth.get("plant_time_s", 0.0))

    def shift_items(self, shift: int | None = None) -> list[Fed]:
        s = self.shift if shift is None else shift
        return [f for f in self.fed if f.shift == s]

    def finals(self) -> int:
        done = len(self.finals_reported)
        return done

    def progress_value(self) -> float:
        fraction = (self.plant_s() - self.last_final_plant) / self.profile.item_plant_s
        return self.finals() + min(max(fraction, 0.0), 0.99)

    def tag(self) -> str:
        return f"[{self.finals():>{len(str(self.profile.items))}}/{self.profile.items}]"

    def state(self) -> str:
        """The machine's state; "down" when the daemon process is gone, "unreachable"
        when it lives but did not answer in time (a loaded machine)."""
        if self.status is not None:
            return self.status.get("state", "unreachable")
        return "unreachable" if self.daemon is not None and self.daemon.alive() else "down"

    # -- run -------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        self.folder.mkdir(parents=True, exist_ok=True)
        self.say(f"sim soak: profile {self.profile.name}, {self.profile.items} items, {len(self.plan)} faults, "
                 f"K = {self.speed:g}, seed {self.options.seed}, folder {self.folder}")
        run_options = RunOptions(config=self.options.config, items=self.profile.items, seed=self.options.seed,
                                 speed=self.speed)
        config_path = run_config(run_options, self.folder)
        self._adapt_config(config_path)
        from cellctl.config.cell import load_cell_config

        config = load_cell_config(config_path)
        from sim_backends.plant.items import BOX_COUNT, box_centre_mm

        centres = [box_centre_mm(i) for i in range(BOX_COUNT)]
        self.box_index = {b.name: plant_box_index(b, centres) for b in config.cycle.boxes}
        previous = None
        if threading.current_thread() is threading.main_thread():
            # SIGTERM (a CI timeout, `kill`) ends the soak like Ctrl-C: processes closed, report written.
            previous = signal.signal(signal.SIGTERM, _interrupt)
        try:
            return self._run(config_path, config)
        finally:
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)

    def _run(self, config_path: Path, config: Any) -> dict[str, Any]:
        timeout_s = self.options.timeout_s or (600.0 + self.profile.items * 120.0 / min(self.speed, 4.0))
        deadline = time.monotonic() + timeout_s
        try:
            self.sim = SimProcess(config_path, self.speed, self.folder / "sim-serve.log")
            self.daemon_config = daemon_config(config_path, self.sim.urls, self.folder)
            self.truth = self.sim.truth()
            self.t0_plant = self.last_final_plant = self.plant_s()
            self.start_daemon()
            self.operator_start("start-up")
            while True:
                self.tick()
                if self.finished():
                    break
                if time.monotonic() > deadline:
                    self.error = (f"soak timed out after {timeout_s:.0f} s real with {self.finals()} of "
                                  f"{self.profile.items} items through")
                    break
                time.sleep(0.25)
        except KeyboardInterrupt:
            self.error = "interrupted (Ctrl-C)"
            raise
        except (CellError, OSError) as err:
            self.error = f"{type(err).__name__}: {err}"
            log.error("soak_failed", error=self.error)
        finally:
            try:
                self.shutdown()
            finally:
                report = self.write_report()
        return report

    def _adapt_config(self, config_path: Path) -> None:
        """The run copy of the config: the arm's speed fraction, and the belt no faster
        in REAL time than :attr:`SoakOptions.belt_real_mm_s`: the photo-eyes are polled
        over Modbus in real time, and at K × 250 mm/s a small cloth (124 mm, No.10)
        blocks the beam for 0.12 s, less than a poll takes on a loaded machine, so
        arrivals were missed (the first soaks lost items that way)."""
        import yaml

        from cellctl.config.loader import load_yaml

        data = load_yaml(config_path)
        cycle = dict(data.get("cycle") or {})
        cycle["arm_speed_fraction"] = self.options.speed_fraction
        belt = float(cycle.get("belt_speed_mm_s", 250.0))
        cycle["belt_speed_mm_s"] = round(min(belt, self.options.belt_real_mm_s / self.speed), 1)
        data["cycle"] = cycle
        # The drive's communication watchdog runs in PLANT time, the driver's keep-alives
        # in real time: K × the configured period keeps the real cell's real-time margin
        # (at K = 4, 0.5 s plant is 0.125 s real, less than a stall on a loaded machine).
        conveyor = dict(data.get("conveyor") or {})
        timeout = conveyor.get("comm_timeout_s", 0.5)
        if timeout:
            conveyor["comm_timeout_s"] = round(min(float(timeout) * self.speed, 655.0), 3)
        data["conveyor"] = conveyor
        config_path.write_text(yaml.safe_dump(data, sort_keys=False))

    def shutdown(self) -> None:
        if self.daemon is not None:
            self.daemon.terminate()
            self.daemon = None
        if self.sim is not None:
            try:
                self.truth = self.sim.truth()
                self.records = read_ledger(self.ledger_path())
            except (OSError, ValueError):
                pass
            self.sim.close()
            self.sim = None

    def start_daemon(self) -> None:
        self.daemon_number += 1
        self.daemon = DaemonProcess(self.daemon_config, self.folder, self.ledger_path(), self.speed,
                                    self.daemon_number)
        self.poll_status()

    def poll_status(self) -> None:
        try:
            self.status = self.daemon.status() if self.daemon is not None and self.daemon.alive() else None
        except CellError:
            self.status = None

    # -- one period -------------------------------------------------------------

    def sim_call(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        """A frame-server request, retried: on a loaded machine a reply can take
        longer than the client's timeout (the server renders frames meanwhile)."""
        for attempt in range(4):
            try:
                if method == "GET":
                    return self.sim.get(path, timeout_s=15.0)
                if method == "DELETE":
                    return self.sim.delete(path, timeout_s=15.0)
                return self.sim.post(path, body or {}, timeout_s=15.0)
            except urllib.error.HTTPError:
                raise  # the server answered: a refusal, not a stall
            except OSError as err:  # TimeoutError, URLError, a reset connection
                if attempt == 3 or self.sim.process.poll() is not None:
                    raise
                log.warning("soak_sim_retry", path=path, error=str(err))
                time.sleep(1.0)
        return None

    def observe(self) -> None:
        """Truth and ledger now; new ledger records matched to plant items."""
        self.truth = self.sim_call("GET", "/truth")
        self.track.append((time.time(), {i["id"]: (i["state"], float(i["y_mm"])) for i in self.truth.get("items", [])}))
        self.records = read_ledger(self.ledger_path())
        self.match_arrivals()

    def match_arrivals(self) -> None:
        """Which plant item a new ledger record is: the fed item of this box set
        that was arriving when the record was added -- the most downstream
        unmatched fed item on the belt in the poll nearest the record's
        ``arrived_at`` (the feeder puts an item on the belt only when every item
        there has its record, so there is one).  When the plant caught up after
        a stall of its process, the item may already be past the model station
        (the edge came late), or off the belt: then the earliest unmatched fed
        item.  Order alone is not enough: an arrival the daemon missed while it
        was down would shift every later pair."""
        shift = self.shift_items()
        fed = {f.plant_id for f in shift}
        taken = set(self.match.values())
        for record in self.records:
            if record.item_id in self.match or record.item_id in self.unmatched:
                continue
            try:
                arrived = datetime.fromisoformat(record.arrived_at.replace("Z", "+00:00")).timestamp()
            except ValueError:
                arrived = time.time()
            if not self.track:
                continue
            _, seen = min(self.track, key=lambda entry: abs(entry[0] - arrived))
            candidates = [(y, pid) for pid, (state, y) in seen.items()
                          if pid in fed and pid not in taken and state == "on_belt"]
            plant_id = max(candidates)[1] if candidates else None
            if plant_id is None:
                states = {pid: state for pid, (state, _) in seen.items()}
                plant_id = next((f.plant_id for f in shift if f.plant_id not in taken
                                 and states.get(f.plant_id) not in (None, "removed_by_operator")), None)
            if plant_id is not None:
                self.match[record.item_id] = plant_id
                taken.add(plant_id)
            else:
                self.unmatched.add(record.item_id)  # an arrival no fed item explains
                log.warning("soak_unmatched_arrival", item=record.item_id)

    def fed_of(self, record: Any) -> Fed | None:
        plant_id = self.match.get(record.item_id)
        return next((f for f in self.fed if f.plant_id == plant_id), None) if plant_id else None

    def tick(self) -> None:
        self.observe()
        self.poll_status()
        self.note_finals()
        self.feed()
        self.faults_step()
        self.operator_step()
        self.box_change_step()
        if time.monotonic() - self._last_write > 5.0:
            self.write_report()

    def note_finals(self) -> None:
        for record in self.records:
            state = record.state.value
            fed = self.fed_of(record)
            if state not in FINAL or record.item_id in self.finals_reported or fed is None:
                continue
            self.finals_reported.add(record.item_id)
            self.last_final_plant = self.plant_s()
            where = record.box if state == "placed" else (record.reject_reason or record.attention_reason or "")
            self.say(f"{self.tag()} {fed.plant_id} {state} {where} | faults {len(self.faults)} | "
                     f"state {self.state()}")

    def shift_settled(self) -> bool:
        """Every record of this box set final, nothing in the pads, no fed item
        still on the belt (a rejected one rides into the bin with the next belt run),
        and every fed item seen by the plant: an item fed in this very tick is not
        in the last truth yet (shipping then would record it in the next set's ledger)."""
        if self._pending_feed is not None or any(r.state.value not in FINAL for r in self.records):
            return False
        plant = {i["id"]: i["state"] for i in self.truth.get("items", [])}
        if "held" in plant.values():
            return False
        return not any(plant.get(f.plant_id) in ("on_belt", None) for f in self.shift_items())

    def finished(self) -> bool:
        if len(self.fed) < self.profile.items or self.active is not None or self.next_fault < len(self.plan):
            return False
        if self.shift_settled():
            return True
        if any(r.state.value not in FINAL for r in self.records) or self.state() != "Execute":
            self.settle_since = None
            return False
        # All final: the cycle's arrival polls run the belt, so a last rejected item
        # rides into the bin; an item that stays on the belt is reported as such.
        self.settle_since = self.settle_since or time.monotonic()
        return time.monotonic() - self.settle_since > 60.0

    # -- feeding ------------------------------------------------------------------

    def feed(self) -> None:
        truth_items = {i["id"]: i for i in self.truth.get("items", [])}
        if self._pending_feed is not None:
            if self._pending_feed["id"] in truth_items:
                self._pending_feed = None  # the server took it although its reply was lost
            else:
                self.sim.post("/items", self._pending_feed, timeout_s=15.0)
                self._pending_feed = None
        on_belt = [i for i in truth_items.values() if i["state"] == "on_belt"]
        in_shift = len(self.shift_items())
        if (self._pending_feed is None and len(self.fed) < self.profile.items and in_shift < BOX_SET
                and self.state() == "Execute" and not any(i["y_mm"] < FEED_CLEAR_Y_MM for i in on_belt)
                and self.belt_waits_for_arrival(on_belt)):
            number = len(self.fed) + 1
            cloth = (number - 1) % CLOTHS
            wrong = bool(self.profile.wrong_every) and number % self.profile.wrong_every == 0
            spec = {"cloth": cloth, "id": f"soak-{number:03d}-cloth{cloth + 1:02d}",
                    "x_mm": -700.0 + float(self.rng.uniform(-20, 20)), "y_mm": ENTRY_Y_MM,
                    "theta_deg": float(self.rng.uniform(-15, 15))}
            self._pending_feed = spec
            self.fed.append(Fed(number, spec["id"], cloth, self.shift, "reject" if wrong else "box"))
            try:
                self.sim.post("/items", spec, timeout_s=15.0)
                self._pending_feed = None
            except urllib.error.HTTPError:
                raise
            except OSError as err:  # stalled: the next period's truth tells whether it was taken
                log.warning("soak_feed_stalled", item=spec["id"], error=str(err))
        # Slip (and the wrong-item swap) once the item's model photo is taken (as sim run's feeder).
        for record in self.records:
            item = self.fed_of(record)
            if item is None or item.slipped or record.state.value == "arrived":
                continue
            item.slipped = True
            plant = truth_items.get(item.plant_id)
            if plant is None or plant["state"] != "on_belt" or record.state.value in FINAL:
                continue
            change: dict[str, Any] = {
                "x_mm": plant["x_mm"] + float(self.rng.uniform(-1, 1)) * self.options.slip_mm,
                "theta_deg": plant["theta_deg"] + float(self.rng.uniform(-1, 1)) * self.options.slip_deg}
            if item.expected == "reject":
                change["cloth"] = (item.cloth + CLOTHS // 2) % CLOTHS
            try:
                self.sim_call("POST", f"/items/{item.plant_id}", change)
            except OSError as err:  # 400: it left the belt meanwhile
                log.info("slip_refused", item=item.plant_id, error=str(err))

    def belt_waits_for_arrival(self, on_belt: list[dict[str, Any]]) -> bool:
        """The next item only when every item on the belt has its ledger record and
        none is still to be indexed: an item fed during an index would ride past the
        model station's photo-eye with the belt, never seen."""
        states = {self.match[r.item_id]: r.state.value for r in self.records if r.item_id in self.match}
        fed = {f.plant_id for f in self.fed}
        for item in on_belt:
            if item["id"] not in fed:
                continue
            state = states.get(item["id"])
            if state is None or state in ("arrived", "modelled"):
                return False
        return True

    # -- faults ---------------------------------------------------------------------

    def box_change_step(self) -> None:
        fed = self.shift_items()
        if len(fed) < BOX_SET or len(self.fed) >= self.profile.items or self.active is not None:
            return
        if not self.shift_settled():
            return
        self.say(f"{self.tag()} box change: boxes of box set {self.shift + 1} shipped, new ledger")
        self.daemon.terminate()
        self.daemon = None
        self.observe()
        self.snapshot_shift()
        for item in self.truth.get("items", []):
            if item["state"] == "in_box":
                self.shipped[item["id"]] = item["box"]
                self.sim_call("DELETE", f"/items/{item['id']}")
        self.box_changes += 1
        self.shift += 1
        self.start_daemon()
        self.operator_start("box change", planned=True)

    def snapshot_shift(self) -> None:
        """The items of the finished box set, as they are now (ledger and plant)."""
        self.shift_records = getattr(self, "shift_records", {})
        self.shift_records[self.shift] = read_ledger(self.ledger_path())

    # -- the report ----------------------------------------------------------------------

    def item_reports(self) -> tuple[list[dict[str, Any]], int]:
        shift_records = dict(getattr(self, "shift_records", {}))
        shift_records[self.shift] = self.records
        plant = {i["id"]: i for i in self.truth.get("items", [])}
        items, extra = [], 0
        for shift in range(self.shift + 1):
            records = shift_records.get(shift, [])
            by_plant = {self.match[r.item_id]: r for r in records if r.item_id in self.match}
            extra += sum(1 for r in records if r.item_id not in self.match)
            for item in self.shift_items(shift):
                record = by_plant.get(item.plant_id)
                truth = plant.get(item.plant_id, {})
                state, box = truth.get("state", "missing"), truth.get("box")
                if item.plant_id in self.shipped:
                    state, box = "in_box", self.shipped[item.plant_id]
                items.append({
                    "number": item.number, "plant_id": item.plant_id, "cloth": item.cloth, "shift": shift,
                    "expected": item.expected, "ledger_id": record.item_id if record else None,
                    "ledger_state": record.state.value if record else None,
                    "ledger_box": record.box if record else None,
                    "box_index": self.box_index.get(record.box) if record and record.box else None,
                    "reject_reason": record.reject_reason if record else None,
                    "attention_step": record.attention_step if record else None,
                    "attention_reason": record.attention_reason if record else None,
                    "plant_state": state, "plant_box": box, "plant_history": truth.get("history", []),
                })
        return items, extra

    def write_report(self) -> dict[str, Any]:
        from sim_backends.soak.accounting import classify

        items, extra = self.item_reports()
        outcome_of = {i["plant_id"]: classify(i)[0] for i in items}
        for fault in self.faults:
            fault["item_outcome"] = outcome_of.get(fault.get("plant_item")) if fault.get("plant_item") else None
        truth_safety = self.truth.get("safety") or {
            "motion_while_estop_open": self.truth.get("motion_while_estop_open", 0)}
        run = {
            "profile": self.profile.name, "seed": self.options.seed, "speed": self.speed,
            "items_planned": self.profile.items, "faults_planned": len(self.plan),
            "operator_interventions": self.interventions, "daemon_restarts": self.daemon_restarts,
            "interventions_without_fault": self.spontaneous,
            "following_error_faults": int(self.truth.get("following_error_faults", 0)),
            "operator_refed_unseen_arrivals": self.refed,
            "box_changes": self.box_changes,
            "plant_time_s": round(self.plant_s() - self.t0_plant, 1),
            "real_time_s": round(time.monotonic() - self.started_real, 1),
            "folder": str(self.folder), "error": self.error,
        }
        summary = summarize(items, self.faults, extra_records=extra, safety=truth_safety, run=run)
        report = {"summary": summary, "faults": self.faults, "operator": self.operator_log,
                  "safety_events": list(truth_safety.get("events", []))[-20:], "items": items,
                  "plan": [f.as_dict() for f in self.plan]}
        path = self.folder / "report.json"
        temporary = path.with_suffix(".json.tmp")
        temporary.write_text(json.dumps(report, indent=1, default=str))
        temporary.replace(path)
        self._last_write = time.monotonic()
        return report


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def run_soak(options: SoakOptions, progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run the soak; returns the report (``report["summary"]`` is the JSON summary)."""
    return Soak(options, progress).run()
