"""``cellctl daemon``: wiring and lifecycle of the long-running service.

Start-up: logs (structlog JSON on stdout → journald), configuration, devices
(none with ``--dry-run``), the ledger (``recover()`` once), the PackML
machine, the control API socket, the supervisor loop; then ``READY=1`` —
every driver is connected by then.  ``STATUS=`` follows every PackML
transition; ``WATCHDOG=1`` is sent only while the supervisor loop's heartbeat
is fresh (:class:`~cellctl.daemon.notify.WatchdogPinger`).

SIGTERM/SIGINT → ``STOPPING=1`` → controlled stop (PackML Stop: motion stopped
under control, conveyor stopped, outputs to their safe state) → API closed →
exit 0.

Test hook: with ``CELLCTL_TEST_HOOKS=1`` in the environment, SIGUSR1 makes
the supervisor loop hang (it stops beating and ticking until shutdown), so a
test can show that the watchdog pings stop.  Without the variable SIGUSR1 is
logged and ignored.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cellctl import logs
from cellctl.daemon.audit import AuditLog
from cellctl.daemon.controller import PackMLController
from cellctl.daemon.logbuffer import LogBuffer
from cellctl.daemon.notify import Heartbeat, Notifier, WatchdogPinger, watchdog_interval_s
from cellctl.daemon.server import ControlServer
from cellctl.errors import CellError
from cellctl.supervisor.packml import PackMLMachine, Transition

DEFAULT_SOCKET = "/run/cellctl/control.sock"       # RuntimeDirectory=cellctl
DEFAULT_LEDGER = "/var/lib/cellctl/ledger.sqlite3"  # StateDirectory=cellctl (CycleConfig.ledger)
DEFAULT_AUDIT = "/var/log/cellctl/audit.jsonl"     # LogsDirectory=cellctl
TEST_HOOKS_ENV = "CELLCTL_TEST_HOOKS"


@dataclass
class DaemonOptions:
    config: Path | None = None
    dry_run: bool = False
    socket_path: Path = Path(DEFAULT_SOCKET)
    audit_path: Path = Path(DEFAULT_AUDIT)
    ledger_path: Path | None = Path(DEFAULT_LEDGER)  # None: no ledger
    #: Take the ledger path from the config's cycle.ledger (when --ledger is not given).
    ledger_from_config: bool = False
    #: Connect the servo link too (off: conveyor and I/O only).
    servo: bool = True
    metrics_port: int | None = None
    #: A simulated plant's clock rate (``cellctl sim serve --speed K``); 1 on a real cell.
    plant_speed: float = 1.0
    #: Seed of the recognition's GA (reproducible runs).
    seed: int = 0
    period_s: float = 0.02
    log_level: str = "info"


class SupervisorLoop:
    """The supervisor's periodic loop: beat the heartbeat, tick the machine."""

    def __init__(self, controller: PackMLController, heartbeat: Heartbeat, period_s: float,
                 alive: Any = None) -> None:
        self.controller = controller
        #: ``alive() -> str``: "" while every thread of the cell runs, else what died
        #: (then the loop stops beating: systemd's watchdog restarts the service).
        self.alive = alive
        self._dead_reported = False
        self.heartbeat = heartbeat
        self.period_s = period_s
        self._stop = threading.Event()
        self._hang = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cellctl-supervisor", daemon=True)
        self.log = logs.get_logger("daemon.loop")

    def start(self) -> None:
        self._thread.start()

    def hang(self) -> None:
        """Test hook: the loop stops beating (as a deadlocked loop would)."""
        self._hang.set()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            if self._hang.is_set():
                self.log.warning("test hook: supervisor loop hangs until shutdown")
                self._stop.wait()
                return
            dead = self.alive() if self.alive is not None else ""
            if dead:
                if not self._dead_reported:
                    self.log.error("a thread of the cell died; watchdog pings stop", thread=dead)
                    self._dead_reported = True
                continue
            self.heartbeat.beat()
            try:
                self.controller.tick()
            except Exception as err:  # keep looping; the machine aborts on action failures
                self.log.error("supervisor tick failed", error=repr(err))


def status_line(snapshot: dict[str, Any]) -> str:
    """The systemd STATUS= text.

    >>> status_line({"state": "Idle", "state_current": 4, "unit_mode": "Production"})
    'PackML Idle (4), mode Production'
    """
    return f"PackML {snapshot['state']} ({snapshot['state_current']}), mode {snapshot['unit_mode']}"


def has_cameras(config: Any) -> bool:
    """True when the configuration names the model camera and the hand pair:
    the whole cell, with the pick cycle."""
    if config is None:
        return False
    devices = getattr(config.cameras, "devices", None) or {}
    return all(name in devices for name in ("model", "left", "right"))


def make_motion(config: Any, link: Any) -> Any:
    """Homing and jogging on ``link`` (:class:`cellctl.daemon.motion.DaemonMotion`)."""
    from cellctl.daemon.motion import DaemonMotion
    from cellctl.kinematics.ik import Pa10Kinematics
    from cellctl.motion.workspace import Workspace

    kin = Pa10Kinematics(config.arm_config())
    return DaemonMotion(link, kin, Workspace(kin))


def start_cell(config: Any, ledger_path: Path | None, options: "DaemonOptions") -> tuple[Any, Any, Any]:
    """Build and start the cell controller on the configured drivers.

    Returns ``(cell, devices, motion)``: ``devices`` is the API's view of the
    drivers (stops, safe outputs, forcing), ``motion`` homing and jogging.
    Every link is proven before this returns (READY=1 follows it)."""
    from cellctl.cell.controller import CellController
    from cellctl.cell.devices import build_devices
    from cellctl.daemon.devices import CellDeviceSet
    from cellctl.errors import ConfigError

    if ledger_path is None:
        raise ConfigError("the pick cycle needs the item ledger: drop --no-ledger (or run with --no-servo)")
    built = build_devices(config, speed=options.plant_speed)
    cell = CellController(config, built, ledger_path=ledger_path, seed=options.seed)
    try:
        cell.start()  # opens and proves the servo link, the cameras and the coupler
        built.conveyor.status()  # proves the conveyor link
        devices = CellDeviceSet(built.conveyor, built.io, built.servo, owned=False)
        motion = make_motion(config, built.servo)
    except BaseException:
        cell.close()
        raise
    if cell.recovered:
        logs.get_logger("daemon").warning("items need attention after restart", items=cell.recovered)
    return cell, devices, motion


def load_config(path: Path | None) -> Any:
    """The cell configuration (:class:`~cellctl.config.cell.CellConfig`), or None."""
    if path is None:
        return None
    from cellctl.config.cell import load_cell_config

    return load_cell_config(path)


def run(options: DaemonOptions) -> int:
    """Run the daemon until SIGTERM/SIGINT; returns the exit code."""
    logs.configure(options.log_level, json=True, stream=sys.stdout)
    log_buffer = LogBuffer()
    log_buffer.install()
    log = logs.get_logger("daemon")
    config = load_config(options.config)

    closers: list[Any] = []  # closed in reverse order on the way out
    stop = threading.Event()
    loop: SupervisorLoop | None = None

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("signal received", signal=signal.Signals(signum).name)
        stop.set()

    def on_test_hook(_signum: int, _frame: Any) -> None:
        if os.environ.get(TEST_HOOKS_ENV) == "1" and loop is not None:
            loop.hang()
        else:
            log.warning("SIGUSR1 ignored (test hooks are off)")

    # Installed first, so a SIGTERM during start-up (devices connecting) still
    # ends in the controlled stop below.
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGUSR1, on_test_hook)
    try:
        devices = None
        cell = None
        motion = None
        ledger = None
        ledger_path = options.ledger_path
        if options.ledger_from_config and config is not None:
            ledger_path = config.resolve(config.cycle.ledger)
        if not options.dry_run and options.servo and has_cameras(config):
            # The whole cell: the cell controller owns ledger, machine, interlocks,
            # acting states and the pick cycle; the API drives its machine.
            cell, devices, motion = start_cell(config, ledger_path, options)
            closers.append(cell.close)
            machine, ledger = cell.machine, cell.ledger
        else:
            if not options.dry_run:
                from cellctl.daemon.devices import connect_devices

                devices = connect_devices(config, with_servo=options.servo)
                closers.append(devices.close)
                if devices.servo is not None:
                    motion = make_motion(config, devices.servo)
            machine = PackMLMachine()
            if ledger_path is not None:
                from cellctl.ledger import Ledger, TransitionRecorder

                ledger = Ledger.open(ledger_path)
                closers.append(ledger.close)
                recovered = ledger.recover()
                if recovered:
                    log.warning("items need attention after restart", items=[r.item_id for r in recovered])
                # Commits from its own thread: no fsync inside a command or an interlock tick.
                recorder = TransitionRecorder(ledger).start()
                machine.add_listener(recorder)
                closers.append(recorder.close)
        audit = AuditLog(options.audit_path)
        closers.append(audit.close)

        outputs = tuple(config.io.outputs) if config is not None else None
        controller = PackMLController(machine, devices=devices, ledger=ledger, log_buffer=log_buffer,
                                      complete_acting_states=cell is None, cell=cell, motion=motion,
                                      **({"outputs": outputs} if outputs else {}))
        closers.append(controller.close)

        if devices is not None and cell is None:
            # A busy pure-Python thread may hold the GIL for the switch interval
            # (5 ms by default): 0.5 ms keeps the 5 ms interlock tick on time
            # (cellctl.supervisor.interlocks, "Threading model").
            sys.setswitchinterval(0.0005)
            from cellctl.supervisor.interlocks import InterlockConfig, InterlockLogic, InterlockLoop, device_outputs

            interlocks = InterlockLoop(machine, InterlockLogic(InterlockConfig()), devices.read_interlock_inputs,
                                       device_outputs(devices.quick_stop, devices.stop_conveyor))
            interlocks.start()
            closers.append(interlocks.close)
        notifier = Notifier.from_environ()

        metrics = None
        if options.metrics_port is not None:
            from cellctl.daemon.metrics import Metrics

            metrics = Metrics()
            machine.add_listener(metrics.on_transition)
            if cell is not None:
                cell.observers.append(metrics.on_cycle_event)
            port = metrics.serve(options.metrics_port)
            closers.append(metrics.close)
            log.info("metrics endpoint", url=f"http://127.0.0.1:{port}/metrics")

        def publish(transition: Transition) -> None:
            # The transition's own state: by delivery time the machine may have moved on.
            notifier.status(status_line({"state": transition.to_state.title,
                                         "state_current": int(transition.to_state),
                                         "unit_mode": transition.mode.title}))
            log.info("packml transition", sequence=transition.sequence, from_state=transition.from_state.title,
                     to_state=transition.to_state.title, kind=transition.kind, source=transition.source,
                     reason=transition.reason)

        machine.add_listener(publish)

        server = ControlServer(options.socket_path, controller, audit, metrics=metrics)
        server.start()
        closers.append(server.close)

        heartbeat = Heartbeat()
        loop = SupervisorLoop(controller, heartbeat, options.period_s,
                              alive=cell.threads_alive if cell is not None else None)
        loop.start()
        closers.append(loop.stop)

        interval = watchdog_interval_s()
        if interval is not None:
            # A beat older than half the watchdog period means the loop is stuck.
            pinger = WatchdogPinger(notifier, heartbeat, interval_s=interval,
                                    max_age_s=max(interval / 2, 5 * options.period_s))
            pinger.start()
            closers.append(pinger.stop)

        notifier.ready(status_line(machine.snapshot()))
        log.info("daemon ready", socket=str(options.socket_path), dry_run=options.dry_run,
                 watchdog_s=interval, pid=os.getpid())
        while not stop.wait(0.5):
            pass

        notifier.stopping("controlled stop")
        try:
            final = controller.controlled_stop()
        except CellError as err:
            # Exit non-zero: systemd records the failure; the unit's KillMode ends the rest.
            log.error("controlled stop incomplete", error=str(err))
            return 1
        log.info("controlled stop done", state=final)
        return 0
    finally:
        for close in reversed(closers):
            try:
                close()
            except Exception as err:
                log.error("error while closing", error=repr(err))
        log.info("daemon exit")
