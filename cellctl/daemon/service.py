"""``cellctl daemon``: wiring and lifecycle of the long-running service.

Start-up: logs (structlog JSON on stdout → journald), configuration, the
cell (:func:`cellctl.cell.build.build_cell`: ledger recovered once, devices
proven, interlocks, acting states, cycle -- none of it wired here), the
control API socket on an :class:`~cellctl.daemon.controller.ApiController`,
the supervisor loop; then ``READY=1`` — every driver is connected by then.
``STATUS=`` follows every PackML transition; ``WATCHDOG=1`` is sent only while
the supervisor loop's heartbeat is fresh
(:class:`~cellctl.daemon.notify.WatchdogPinger`), and the loop beats only
after a supervisor tick that passed (every thread of the cell alive).

SIGTERM/SIGINT → ``STOPPING=1`` → controlled stop (PackML Stop: the cycle
stops at a safe point, conveyor stopped, outputs to their safe state) → API
closed → exit 0.

Test hook: with ``CELLCTL_TEST_HOOKS=1`` in the environment, SIGUSR1 makes
the cell's acting-state loop hang (:meth:`CellController.hang`): the
supervisor tick fails from then on, so a test can show that the watchdog
pings stop.  Without the variable SIGUSR1 is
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
from cellctl.cell.build import CellOptions, build_cell
from cellctl.daemon.audit import AuditLog
from cellctl.daemon.controller import ApiController
from cellctl.daemon.logbuffer import LogBuffer
from cellctl.daemon.notify import Heartbeat, Notifier, WatchdogPinger, watchdog_interval_s
from cellctl.daemon.server import ControlServer
from cellctl.errors import KNOWN_ERRORS
from cellctl.supervisor.packml import Transition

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
    #: Starts the plant link (MQTT, OPC UA) from the configuration once the cell runs:
    #: ``(config, controller, ledger, audit, source=) -> closable | None``; the CLI passes
    #: cellctl.plant.link.start_plant_link (the daemon layer does not import the plant's).
    plant_link: Any = None


class SupervisorLoop:
    """The daemon's periodic loop: one supervisor tick, then the heartbeat.

    ``controller.tick()`` raises when the cell is not healthy (a thread of the
    cell died); the heartbeat is beaten only after a tick that passed, so
    systemd's watchdog restarts a daemon whose cell stopped working."""

    def __init__(self, controller: Any, heartbeat: Heartbeat, period_s: float) -> None:
        self.controller = controller
        self.heartbeat = heartbeat
        self.period_s = period_s
        self._failing = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cellctl-supervisor", daemon=True)
        self.log = logs.get_logger("daemon.loop")

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                self.controller.tick()
            except Exception as err:  # no beat: the watchdog pings stop
                if repr(err) != self._failing:
                    self.log.error("supervisor tick failed; watchdog pings stop", error=repr(err))
                    self._failing = repr(err)
                continue
            if self._failing:
                self.log.info("supervisor tick passes again", was=self._failing)
                self._failing = ""
            self.heartbeat.beat()


def status_line(snapshot: dict[str, Any]) -> str:
    """The systemd STATUS= text.

    >>> status_line({"state": "Idle", "state_current": 4, "unit_mode": "Production"})
    'PackML Idle (4), mode Production'
    """
    return f"PackML {snapshot['state']} ({snapshot['state_current']}), mode {snapshot['unit_mode']}"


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
    cell: Any = None

    def on_signal(signum: int, _frame: Any) -> None:
        log.info("signal received", signal=signal.Signals(signum).name)
        stop.set()

    def on_test_hook(_signum: int, _frame: Any) -> None:
        if os.environ.get(TEST_HOOKS_ENV) == "1" and cell is not None:
            cell.hang()
        else:
            log.warning("SIGUSR1 ignored (test hooks are off)")

    # Installed first, so a SIGTERM during start-up (devices connecting) still
    # ends in the controlled stop below.
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGUSR1, on_test_hook)
    try:
        ledger_path = options.ledger_path
        if options.ledger_from_config and config is not None:
            ledger_path = config.resolve(config.cycle.ledger)
        cell = build_cell(config, CellOptions(dry_run=options.dry_run, servo=options.servo, ledger_path=ledger_path,
                                              plant_speed=options.plant_speed, seed=options.seed))
        closers.append(cell.close)
        cell.start()  # every link proven before READY=1
        machine = cell.machine
        audit = AuditLog(options.audit_path)
        closers.append(audit.close)

        controller = ApiController(cell, log_buffer=log_buffer)
        closers.append(controller.close)
        notifier = Notifier.from_environ()

        metrics = None
        if options.metrics_port is not None:
            from cellctl.daemon.metrics import Metrics

            metrics = Metrics()
            machine.add_listener(metrics.on_transition)
            cell.observers.append(metrics.on_cycle_event)
            port = metrics.serve(options.metrics_port)
            closers.append(metrics.close)
            log.info("metrics endpoint", url=f"http://127.0.0.1:{port}/metrics")

        if options.plant_link is not None and config is not None:
            plant = options.plant_link(config, controller, cell.ledger, audit, source=str(options.config))
            if plant is not None:
                closers.append(plant.close)
                controller.plant_status = plant.status

        def publish(transition: Transition) -> None:
            # The transition's own state: by delivery time the machine may have moved on.
            notifier.status(status_line({"state": transition.to_state.title,
                                         "state_current": int(transition.to_state),
                                         "unit_mode": transition.mode.title}))
            log.info("packml transition", sequence=transition.sequence, from_state=transition.from_state.title,
                     to_state=transition.to_state.title, kind=transition.kind, source=transition.source,
                     reason=transition.reason)

        machine.add_listener(publish)

        from cellctl.daemon.storage import guard_daemon  # no action without its record (disk full)

        storage = guard_daemon(controller, audit, ledger_path, recorders=[cell.recorder])
        closers.append(storage.close)
        server = ControlServer(options.socket_path, controller, audit, metrics=metrics, storage=storage)
        server.start()
        closers.append(server.close)

        heartbeat = Heartbeat()
        loop = SupervisorLoop(controller, heartbeat, options.period_s)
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
        except KNOWN_ERRORS as err:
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
