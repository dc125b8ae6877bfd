"""``cellctl sim up``: the simulated cell for an operator, until SIGTERM/SIGINT.

Two processes, each on the real protocols, as on a cell PC:

1. ``cellctl sim serve`` (the plant and every simulated device,
   :class:`sim_backends.harness.processes.SimProcess`) on a copy of the configuration with
   an empty belt (:func:`sim_backends.harness.configs.run_config`: no start-up items, the
   ledger and photos under the state folder, the timeouts of a loaded machine;
   :func:`_adapt`: the soak's belt and watchdog rules for K, the arm's
   following-error bound of a loaded machine);
2. ``cellctl daemon`` on a copy that points every driver at the URLs that
   ``sim serve`` printed (:func:`sim_backends.harness.configs.daemon_config`), its control
   socket, ledger, audit log and log file under the state folder
   (:class:`sim_backends.harness.processes.DaemonProcess`).

Once the daemon answers ``status``, ONE JSON line goes to stdout (and
``up.json`` into the state folder): ``socket``, ``ledger``, ``conveyor``,
``io``, ``servo``, ``cameras`` (the device URLs), ``state_dir``, ``config``
(the daemon's copy), ``logs`` and ``pid``.  Every operator command then works
against it (``--socket``, or ``CELLCTL_SOCKET``).

Items: ``--feed N`` (and ``cellctl sim feed --state-dir DIR --items N``
against a running ``sim up``) put N cloths of Table 1 on the belt at the
entry one at a time, as the running cell takes them -- the next one once no
item on the belt is upstream of :data:`sim_backends.harness.feeder.FEED_CLEAR_Y_MM`
(the previous one has been indexed to the pick station), the rule of the
run's and the soak's feeders.

SIGTERM or SIGINT: the feeder stops, the daemon makes its controlled stop
(SIGTERM), the simulator is terminated; exit 0.  A child that dies on its own
ends ``sim up`` with exit 1 and the log to read.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import tempfile
import threading
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Callable

from cellctl.errors import CellError, ConfigError, SupervisorError
from cellctl.logs import get_logger
from sim_backends.harness.configs import daemon_config, run_config
from sim_backends.harness.feeder import CLOTHS, ENTRY_Y_MM, FEED_CLEAR_Y_MM
from sim_backends.harness.processes import DaemonProcess, SimProcess
from sim_backends.run import RunOptions
from sim_backends.soak.runner import Soak, SoakOptions

log = get_logger("sim.up")

UP_FILE = "up.json"
# The feeder looks at the plant this often (real s).
FEED_POLL_S = 0.25


@dataclass
class UpOptions:
    config: Path = Path("config/cell.sim.yaml")
    state_dir: Path | None = None
    speed: float = 1.0
    feed: int = 0
    seed: int = 0
    serve_timeout_s: float = 120.0
    daemon_timeout_s: float = 180.0


class _Stop(Exception):
    """SIGTERM/SIGINT reached ``sim up``."""


def _on_signal(signum: int, _frame: Any) -> None:
    raise _Stop(signal.Signals(signum).name)


class BeltFeeder:
    """Puts ``count`` items on the belt at the entry, one at a time (see the module docstring).

    ``cameras_url``: the frame server of ``sim serve`` (``POST /items``, ``GET /truth``).
    Item ids are ``<prefix>-NNN-clothCC``; ``prefix`` keeps two feeders of one plant apart.
    """

    def __init__(self, cameras_url: str, count: int, *, prefix: str | None = None, first_cloth: int = 0) -> None:
        self.url = cameras_url.rstrip("/")
        self.count = count
        self.prefix = prefix or f"feed{os.getpid()}"
        self.first_cloth = first_cloth
        self.fed: list[str] = []
        self.error = ""
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _get(self, path: str) -> Any:
        with urllib.request.urlopen(self.url + path, timeout=15.0) as reply:
            return json.loads(reply.read())

    def _post(self, path: str, body: dict[str, Any]) -> Any:
        request = urllib.request.Request(self.url + path, data=json.dumps(body).encode(),
                                         headers={"Content-Type": "application/json"}, method="POST")
        with urllib.request.urlopen(request, timeout=15.0) as reply:
            return json.loads(reply.read())

    @property
    def done(self) -> bool:
        return len(self.fed) >= self.count

    def step(self) -> str | None:
        """Feed the next item if the belt has room; returns its id (None: nothing fed)."""
        if self.done:
            return None
        truth = self._get("/truth")
        items = truth.get("items", [])
        number = len(self.fed) + 1
        cloth = (self.first_cloth + number - 1) % CLOTHS
        item_id = f"{self.prefix}-{number:03d}-cloth{cloth + 1:02d}"
        if any(i.get("id") == item_id for i in items):  # taken although its reply was lost
            self.fed.append(item_id)
            return None
        if any(i["state"] == "on_belt" and i["y_mm"] < FEED_CLEAR_Y_MM for i in items):
            return None
        self._post("/items", {"cloth": cloth, "id": item_id, "x_mm": -700.0, "y_mm": ENTRY_Y_MM, "theta_deg": 0.0})
        self.fed.append(item_id)
        log.info("item_fed", item=item_id, number=number, of=self.count)
        return item_id

    def run(self, progress: Callable[[str], None] | None = None) -> None:
        """Feed until all are on the belt or :meth:`stop`; a stalled request is retried."""
        while not self.done and not self._stop.is_set():
            try:
                fed = self.step()
            except (OSError, ValueError, KeyError) as err:  # a stall or a lost reply: the next truth tells
                self.error = f"feeder: {err}"
                log.warning("feeder_retry", error=str(err))
                fed = None
            if fed and progress is not None:
                progress(fed)
            self._stop.wait(FEED_POLL_S)

    def start(self) -> "BeltFeeder":
        self._thread = threading.Thread(target=self.run, name="cellctl-sim-up-feeder", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(20.0)


def read_up_file(state_dir: Path) -> dict[str, Any]:
    """The JSON line of a running ``sim up`` (its ``up.json``); ConfigError naming the folder."""
    path = Path(state_dir) / UP_FILE
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: not found: is `cellctl sim up --state-dir {state_dir}` running?") from None
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path}: unreadable ({err})") from None
    if not isinstance(data, dict) or "cameras" not in data:
        raise ConfigError(f"{path}: not the file of `cellctl sim up` (no \"cameras\" URL)")
    return data


def feed(state_dir: Path, items: int, progress: Callable[[str], None] | None = None) -> list[str]:
    """``cellctl sim feed``: ``items`` items onto the belt of the ``sim up`` in ``state_dir``;
    returns once all are on the belt (one at a time, as the running cell takes them)."""
    up = read_up_file(state_dir)
    feeder = BeltFeeder(up["cameras"], items, prefix=f"feed{int(time.time()) % 100000}")
    feeder.run(progress)
    return feeder.fed


# The controller's following-error bound of the manual moves (homing, jogs) in the run's
# copy of the arm, as the run's copy of the servo section widens the drives' window
# (RELAXED_TIMEOUTS): on a loaded machine the simulator's process stalls, its plant then
# catches up in one step, and 0.035 rad (config/arm.yaml) aborted jogs for nothing.
RELAXED_FOLLOWING_ERROR_RAD = 0.15


def _adapt(config_path: Path, speed: float) -> None:
    """The soak's adaptation of a run config to K (belt no faster in real time than the
    photo-eyes are polled; the conveyor's comm watchdog scaled to plant time), and the
    arm's following-error bound relaxed (:data:`RELAXED_FOLLOWING_ERROR_RAD`)."""
    import yaml

    from cellctl.config.loader import load_yaml

    Soak._adapt_config(SimpleNamespace(options=SoakOptions(), speed=speed), config_path)
    data = load_yaml(config_path)
    arm = data.get("arm")
    if arm is None:
        from cellctl.kinematics.config import DEFAULT_ARM_FILE

        arm = load_yaml(Path(data.pop("arm_file", None) or DEFAULT_ARM_FILE))
    arm["joints"] = [{**joint, "following_error_max_rad": RELAXED_FOLLOWING_ERROR_RAD} for joint in arm["joints"]]
    data["arm"] = arm
    config_path.write_text(yaml.safe_dump(data, sort_keys=False))


def up(options: UpOptions, emit: Callable[[dict[str, Any]], None],
       say: Callable[[str], None] = lambda text: None) -> int:
    """Start both processes, ``emit`` the JSON line, feed, run until SIGTERM/SIGINT.

    Returns the exit code (0 after a signal; 1 when a child died on its own)."""
    if not Path(options.config).is_file():
        raise ConfigError(f"{options.config}: file not found")
    folder = Path(options.state_dir) if options.state_dir else Path(tempfile.mkdtemp(prefix="cellctl-sim-up-"))
    folder.mkdir(parents=True, exist_ok=True)
    (folder / UP_FILE).unlink(missing_ok=True)
    config_path = run_config(RunOptions(config=options.config, items=0, seed=options.seed, speed=options.speed),
                             folder)
    _adapt(config_path, options.speed)
    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    sim: SimProcess | None = None
    daemon: DaemonProcess | None = None
    feeder: BeltFeeder | None = None
    code = 0
    try:
        say(f"sim up: starting the simulated devices (K = {options.speed:g}), state in {folder}")
        # Ctrl-C in a terminal reaches the whole process group: the children start with
        # SIGINT blocked (the mask is inherited across exec), so the simulator stays up
        # while the daemon makes its controlled stop; sim up stops both with SIGTERM.
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            sim = SimProcess(config_path, options.speed, folder / "sim-serve.log", timeout_s=options.serve_timeout_s)
            daemon_path = daemon_config(config_path, sim.urls, folder)
            ledger = folder / "ledger.sqlite3"
            say("sim up: starting the daemon")
            daemon = DaemonProcess(daemon_path, folder, ledger, options.speed, 1, timeout_s=options.daemon_timeout_s)
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        line = {"socket": str(daemon.socket), "ledger": str(ledger),
                **{key: sim.urls[key] for key in ("conveyor", "io", "servo", "cameras") if key in sim.urls},
                "faults": sim.urls.get("faults_url"), "state_dir": str(folder), "config": str(daemon_path),
                "logs": {"daemon": str(daemon.log_path), "sim": str(folder / "sim-serve.log"),
                         "audit": str(folder / "audit.jsonl")},
                "speed": options.speed, "pid": os.getpid()}
        (folder / UP_FILE).write_text(json.dumps(line) + "\n")
        emit(line)
        if options.feed:
            feeder = BeltFeeder(sim.urls["cameras"], options.feed, prefix="up").start()
        while True:
            if sim.process.poll() is not None:
                raise SupervisorError(f"`cellctl sim serve` exited with code {sim.process.returncode}; "
                                      f"see {folder / 'sim-serve.log'}")
            if not daemon.alive():
                raise SupervisorError(f"the daemon exited with code {daemon.process.returncode}; "
                                      f"see {daemon.log_path}")
            time.sleep(0.5)
    except _Stop as stop:
        say(f"sim up: {stop}: stopping the daemon and the simulated devices")
    except (CellError, OSError) as err:
        say(f"sim up: {err}")
        code = 1
    finally:
        for sig in previous:  # a second signal does not cut the controlled stop short
            signal.signal(sig, signal.SIG_IGN)
        try:
            if feeder is not None:
                feeder.stop()
            if daemon is not None:
                rc = daemon.terminate()
                if rc not in (0, None):
                    say(f"sim up: the daemon exited with code {rc}; see {daemon.log_path}")
            if sim is not None:
                sim.close()
        finally:
            (folder / UP_FILE).unlink(missing_ok=True)
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return code


def main_emit(line: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(line) + "\n")
    sys.stdout.flush()
