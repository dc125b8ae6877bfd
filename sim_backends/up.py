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

The cameras file is copied into the state folder (``cellctl calibrate run`` installs
its result there, never in the configuration it came from); ``--camera-error``
(``sim.camera_error``, :mod:`sim_backends.scene.camera_error`) makes the simulated
cameras differ from it as an uncalibrated cell's do.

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
ends ``sim up`` with exit 1 and the log to read -- unless ``restart`` (``--restart``):
then a daemon that died is started again on the same devices, ledger and socket
(systemd's ``Restart=on-failure``), and ``up.json`` names its new log.

The plant (docs/plant.md): ``--mqtt URL`` and ``--opcua URL`` give the daemon's
copy ``mqtt:`` and ``opcua:`` sections (:func:`plant_sections_for`: the
source configuration's sections, if any, supply the other keys -- credentials,
TLS, nodeset, users; without the options the copy has neither section).  The
site is ``--site`` (``sim``), the cell ids ``cell-1`` … ``cell-N`` or
``--cell-id`` (:func:`cell_ids`).  ``--cells N`` runs N cells side by side, each
its own ``sim serve``, daemon, ledger, seed (``seed + K - 1``) and folder
``STATE_DIR/<cell id>`` (with its own ``up.json``, for ``sim feed``), all on
the one broker; cell K's OPC UA server listens on the given port + K - 1.
With one cell the line and the folder are as above (plus ``cell``, ``site``,
``mqtt``, ``opcua``, ``daemon_pid``, ``restarts``); with several the line is ``{"cells": [one
line per cell], "state_dir", "speed", "pid", "site", "mqtt"}``.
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
from urllib.parse import urlsplit, urlunsplit

from cellctl.errors import CellError, ConfigError, SupervisorError
from cellctl.logs import get_logger
from sim_backends.harness.configs import daemon_config, own_cameras_file, run_config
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
    #: The broker of every cell's ``mqtt:`` section (None: no MQTT).
    mqtt: str | None = None
    #: The first cell's OPC UA endpoint; cell K's port is its port + K - 1 (None: no OPC UA).
    opcua: str | None = None
    cells: int = 1
    site: str = "sim"
    #: The one cell's id, or the stem of several (``NAME-1`` …); None: ``cell-1`` … ``cell-N``.
    cell_id: str | None = None
    #: Start a daemon that died on its own again instead of ending ``sim up``.
    restart: bool = False
    #: The simulated cameras' calibration error (``sim.camera_error``: none, realistic or a seed).
    camera_error: str = "none"


#: More cells than this would not fit a cell PC (each is a simulator and a daemon).
MAX_CELLS = 8


def cell_ids(options: UpOptions) -> list[str]:
    """The cells' ids (each one topic level of ``cellctl/<site>/<cell>``).

    >>> cell_ids(UpOptions(cells=3)), cell_ids(UpOptions(cell_id="press")), cell_ids(UpOptions(cells=2, cell_id="p"))
    (['cell-1', 'cell-2', 'cell-3'], ['press'], ['p-1', 'p-2'])
    """
    if not 1 <= options.cells <= MAX_CELLS:
        raise ConfigError(f"--cells: must be 1 to {MAX_CELLS}, got {options.cells}")
    from cellctl.plant.settings import check_name

    check_name(options.site, "--site")
    if options.cell_id is None:
        return [f"cell-{k}" for k in range(1, options.cells + 1)]
    check_name(options.cell_id, "--cell-id")
    if options.cells == 1:
        return [options.cell_id]
    return [check_name(f"{options.cell_id}-{k}", "--cell-id") for k in range(1, options.cells + 1)]


def plant_sections_for(source: dict[str, Any], options: UpOptions, cell: str, index: int) -> dict[str, Any]:
    """The ``mqtt:``/``opcua:`` sections of cell ``index`` (0-based) named ``cell``,
    checked as the daemon checks them (one-line ConfigError).

    ``source``: the parsed source configuration; its sections supply every key
    but the broker URL, site and cell (``mqtt``) and the endpoint and cell (``opcua``).

    >>> opts = UpOptions(mqtt="mqtt://127.0.0.1:1883", opcua="opc.tcp://127.0.0.1:4840/cellctl/")
    >>> sections = plant_sections_for({"opcua": {"nodeset": "/x.xml"}}, opts, "cell-2", 1)
    >>> sections["mqtt"]["site"], sections["mqtt"]["cell"], sections["opcua"]["endpoint"], sections["opcua"]["nodeset"]
    ('sim', 'cell-2', 'opc.tcp://127.0.0.1:4841/cellctl/', '/x.xml')
    >>> plant_sections_for({}, UpOptions(mqtt="tcp://x"), "cell-1", 0)
    Traceback (most recent call last):
    ...
    cellctl.errors.ConfigError: sim up --mqtt/--opcua: mqtt.url: broker URL must be mqtt://HOST[:PORT] or mqtts://HOST[:PORT] (got 'tcp://x')
    """
    from cellctl.plant.settings import plant_sections

    sections: dict[str, Any] = {}
    if options.mqtt is not None:
        sections["mqtt"] = {**(source.get("mqtt") or {}), "url": options.mqtt, "site": options.site, "cell": cell}
    if options.opcua is not None:
        sections["opcua"] = {**(source.get("opcua") or {}), "endpoint": options.opcua, "cell": cell}
    checked = plant_sections(sections, source="sim up --mqtt/--opcua")
    if checked.opcua is not None and index:
        parts = urlsplit(options.opcua)
        port = checked.opcua.port + index
        if port > 65535:
            raise ConfigError(f"--opcua: cell {index + 1} would listen on port {port} (over 65535)")
        host = f"[{parts.hostname}]" if ":" in str(parts.hostname) else str(parts.hostname)
        sections["opcua"]["endpoint"] = urlunsplit(parts._replace(netloc=f"{host}:{port}"))
    return sections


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
    if isinstance(data, dict) and "cameras" not in data and isinstance(data.get("cells"), list):
        names = ", ".join(str(cell.get("cell")) for cell in data["cells"] if isinstance(cell, dict))
        raise ConfigError(f"{path}: `cellctl sim up` runs {len(data['cells'])} cells here: give the folder of one, "
                          f"--state-dir {Path(state_dir) / '<cell>'} (cells: {names})")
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


class UpCell:
    """One simulated cell of ``sim up``: its ``sim serve``, its daemon, its folder and line."""

    def __init__(self, name: str, index: int, folder: Path, options: UpOptions) -> None:
        self.name, self.index, self.folder, self.options = name, index, folder, options
        self.sim: SimProcess | None = None
        self.daemon: DaemonProcess | None = None
        self.feeder: BeltFeeder | None = None
        self.daemon_path: Path | None = None
        self.ledger = folder / "ledger.sqlite3"
        self.restarts = 0
        self.line: dict[str, Any] = {}

    def prepare(self) -> None:
        """The run's and the daemon's configuration copies (no process yet)."""
        import yaml

        from cellctl.config.loader import load_yaml

        options = self.options
        self.folder.mkdir(parents=True, exist_ok=True)
        (self.folder / UP_FILE).unlink(missing_ok=True)
        self.config_path = run_config(RunOptions(config=options.config, items=0, seed=options.seed + self.index,
                                                 speed=options.speed), self.folder)
        _adapt(self.config_path, options.speed)
        own_cameras_file(self.config_path, self.folder, options.camera_error)
        data = load_yaml(self.config_path)
        self.sections = plant_sections_for(data, options, self.name, self.index)
        # The simulator's copy has no plant sections (it connects to no broker); the
        # daemon's gets those of the options only (start).
        if {"mqtt", "opcua"} & set(data):
            data.pop("mqtt", None)
            data.pop("opcua", None)
            self.config_path.write_text(yaml.safe_dump(data, sort_keys=False))

    def start(self, say: Callable[[str], None]) -> None:
        import yaml

        from cellctl.config.loader import load_yaml

        options = self.options
        self.sim = SimProcess(self.config_path, options.speed, self.folder / "sim-serve.log",
                              timeout_s=options.serve_timeout_s)
        self.daemon_path = daemon_config(self.config_path, self.sim.urls, self.folder)
        if self.sections:
            data = load_yaml(self.daemon_path)
            data.update(self.sections)
            self.daemon_path.write_text(yaml.safe_dump(data, sort_keys=False))
        say(f"sim up: starting the daemon of {self.name}" if options.cells > 1 else "sim up: starting the daemon")
        self._start_daemon()
        sim, daemon = self.sim, self.daemon
        self.line = {"socket": str(daemon.socket), "ledger": str(self.ledger),
                     **{key: sim.urls[key] for key in ("conveyor", "io", "servo", "cameras") if key in sim.urls},
                     "faults": sim.urls.get("faults_url"), "state_dir": str(self.folder),
                     "config": str(self.daemon_path),
                     "logs": {"daemon": str(daemon.log_path), "sim": str(self.folder / "sim-serve.log"),
                              "audit": str(self.folder / "audit.jsonl")},
                     "cell": self.name, "opcua": (self.sections.get("opcua") or {}).get("endpoint"),
                     "daemon_pid": daemon.process.pid, "restarts": self.restarts}

    def _start_daemon(self) -> None:
        self.daemon = DaemonProcess(self.daemon_path, self.folder, self.ledger, self.options.speed,
                                    self.restarts + 1, timeout_s=self.options.daemon_timeout_s)

    def write_up_file(self, extra: dict[str, Any]) -> None:
        (self.folder / UP_FILE).write_text(json.dumps({**self.line, **extra}) + "\n")

    def check(self, say: Callable[[str], None]) -> bool:
        """Raise SupervisorError for a child that died; True when its daemon was restarted."""
        if self.sim.process.poll() is not None:
            raise SupervisorError(f"{self._who()}`cellctl sim serve` exited with code {self.sim.process.returncode}; "
                                  f"see {self.folder / 'sim-serve.log'}")
        if self.daemon.alive():
            return False
        code, log_path = self.daemon.process.returncode, self.daemon.log_path
        if not self.options.restart:
            raise SupervisorError(f"{self._who()}the daemon exited with code {code}; see {log_path}")
        self.daemon.kill()  # reaped; its log closed
        self.restarts += 1
        say(f"sim up: {self._who()}the daemon exited with code {code} (see {log_path}); "
            f"starting it again (restart {self.restarts})")
        log.warning("daemon_restart", cell=self.name, code=code, restart=self.restarts)
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            self._start_daemon()
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        self.line["logs"]["daemon"] = str(self.daemon.log_path)
        self.line.update(daemon_pid=self.daemon.process.pid, restarts=self.restarts)
        return True

    def _who(self) -> str:
        return f"{self.name}: " if self.options.cells > 1 else ""

    def close(self, say: Callable[[str], None]) -> None:
        try:
            if self.feeder is not None:
                self.feeder.stop()
            if self.daemon is not None:
                rc = self.daemon.terminate()
                if rc not in (0, None):
                    say(f"sim up: {self._who()}the daemon exited with code {rc}; see {self.daemon.log_path}")
            if self.sim is not None:
                self.sim.close()
        finally:
            (self.folder / UP_FILE).unlink(missing_ok=True)


def up(options: UpOptions, emit: Callable[[dict[str, Any]], None],
       say: Callable[[str], None] = lambda text: None) -> int:
    """Start every cell's processes, ``emit`` the JSON line, feed, run until SIGTERM/SIGINT.

    Returns the exit code (0 after a signal; 1 when a child died on its own)."""
    if not Path(options.config).is_file():
        raise ConfigError(f"{options.config}: file not found")
    names = cell_ids(options)
    folder = Path(options.state_dir) if options.state_dir else Path(tempfile.mkdtemp(prefix="cellctl-sim-up-"))
    folder.mkdir(parents=True, exist_ok=True)
    (folder / UP_FILE).unlink(missing_ok=True)
    cells = [UpCell(name, index, folder if len(names) == 1 else folder / name, options)
             for index, name in enumerate(names)]
    for cell in cells:  # every configuration checked before any process starts
        cell.prepare()
    previous = {sig: signal.signal(sig, _on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    started: list[UpCell] = []
    common = {"speed": options.speed, "pid": os.getpid()}
    if options.mqtt is not None:
        common.update(site=options.site, mqtt=options.mqtt)
    code = 0

    def publish_line() -> dict[str, Any]:
        for cell in cells:
            cell.write_up_file(common)
        line = ({**cells[0].line, **common} if len(cells) == 1 else
                {"cells": [cell.line for cell in cells], "state_dir": str(folder), **common})
        (folder / UP_FILE).write_text(json.dumps(line) + "\n")
        return line

    try:
        say(f"sim up: starting the simulated devices (K = {options.speed:g}"
            + (f", {len(cells)} cells" if len(cells) > 1 else "") + f"), state in {folder}")
        # Ctrl-C in a terminal reaches the whole process group: the children start with
        # SIGINT blocked (the mask is inherited across exec), so the simulator stays up
        # while the daemon makes its controlled stop; sim up stops both with SIGTERM.
        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            for cell in cells:
                started.append(cell)
                cell.start(say)
        finally:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        emit(publish_line())
        if options.feed:
            for cell in cells:
                cell.feeder = BeltFeeder(cell.sim.urls["cameras"], options.feed,
                                         prefix="up" if len(cells) == 1 else cell.name).start()
        while True:
            if any([cell.check(say) for cell in cells]):
                publish_line()
            time.sleep(0.5)
    except _Stop as stop:
        say(f"sim up: {stop}: stopping the daemon{'s' if len(cells) > 1 else ''} and the simulated devices")
    except (CellError, OSError) as err:
        say(f"sim up: {err}")
        code = 1
    finally:
        for sig in previous:  # a second signal does not cut the controlled stop short
            signal.signal(sig, signal.SIG_IGN)
        try:
            for cell in reversed(started):
                try:
                    cell.close(say)
                except (CellError, OSError) as err:  # the other cells are still stopped
                    say(f"sim up: {cell.name}: {err}")
        finally:
            (folder / UP_FILE).unlink(missing_ok=True)
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return code


def main_emit(line: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(line) + "\n")
    sys.stdout.flush()
