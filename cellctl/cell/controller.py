"""The cell controller: the ONE owner of the running cell.

:class:`CellController` owns the item ledger (opened and recovered once),
the devices (:class:`~cellctl.cell.devices.CellDevices`), the interlock loop,
the PackML machine with its acting-state actions, the pick cycle and manual
motion.  It runs in one of three modes (:attr:`CellController.mode`):

* ``cell`` -- the whole cell: devices with cameras, the pick cycle in Execute;
* ``devices`` -- conveyor, I/O and (optionally) the servo link, no cameras and
  no cycle (commissioning, ``cellctl daemon --config`` without cameras);
* ``dry_run`` -- no devices: the acting states have no action, homing and
  jogging move a joint table, forcing changes an output table.

It is built by :func:`cellctl.cell.build.build_cell` (the daemon, ``cellctl
sim run`` and ``cellctl sim soak`` all build it there).

Start order (:meth:`CellController.start`): ledger (recover items caught
mid-cycle by a restart) → devices (every link proven) → the empty belt's
background photo for the photo models (cell mode) → transition recorder →
interlock loop (5 ms, E-stop/door → safe stop at once, retried until
confirmed) → acting-state loop → manual motion → cycle worker.
:meth:`close` stops them in the reverse order.

Acting states (:func:`~cellctl.supervisor.packml.run_acting_state`, one
thread, ``cellctl-acting``), the same in every mode with devices:

* Resetting switches the compressor on, clears conveyor and drive faults and
  enables the drives;
* Stopping (the controlled stop) lets the cycle finish the item in the pads
  (placed in its box; the cycle parks the arm at the observation pose), waits
  for it to rest, stops the belt (confirmed: the drive reports zero speed) and
  puts the outputs in their safe state; a manual motion is aborted;
* Aborting quick-stops the drives and stops the belt, valves untouched (a
  held item stays held).  Aborted is reached only when both are confirmed;
  until then the machine stays in Aborting with the reason
  (:attr:`CellController.acting_error`) and the actions are retried.

:meth:`start_production` selects Production, resets and starts (Start is
retried while the interlocks refuse it because the air pressure is not yet
stable).

Timing: every device call of the cycle goes through :class:`Timed`, which
adds its wall time to a bucket (belt, io, cameras, vision, sleep); the arm
adapter splits planning from motion.  ``controller overhead = cycle time −
device, motion and recognition time`` (docs/cycle.md).
"""

from __future__ import annotations

import sys
import threading
import time
from collections import defaultdict
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable

from cellctl.cell.devices import CellDevices
from cellctl.cell.manual import Done, DryRunMotion, LinkMotion, ManualMotion
from cellctl.cell.pictures import Pictures
from cellctl.cell.settings import BoxAssigner, box_assigner, cycle_settings
from cellctl.config.cell import CellConfig
from cellctl.config.taught import load_postures, site_path
from cellctl.errors import KNOWN_ERRORS, CellError, ConfigError, SupervisorError
from cellctl.ledger import ItemState, Ledger
from cellctl.ledger.recorder import TransitionRecorder
from cellctl.logs import get_logger
from cellctl.supervisor.cycle import CycleWorker, PickCycle
from cellctl.supervisor.interlocks import InterlockConfig, InterlockLogic, InterlockLoop, IoSnapshot, SafeStop
from cellctl.supervisor.packml import Command, PackMLMachine, State, Transition, UnitMode, run_acting_state

log = get_logger("cell.controller")

MODES = ("cell", "devices", "dry_run")
# PA-10-7C joint names, for a dry run without a configuration (the arm's own otherwise).
JOINTS = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")
# Output names of the I/O coupler (coils 0-9, drivers.io.config.DEFAULT_OUTPUTS), for a dry
# run without a configuration (the config's io.outputs otherwise).
OUTPUTS = ("valve_1", "valve_2", "valve_3", "valve_4", "compressor", "blow_off",
           "light_green", "light_amber", "light_red", "buzzer")
# The coupler output that requests STO of the drives, where the cell has one (io.outputs).
STO_REQUEST_OUTPUT = "sto_request"
# Stopping waits this long (real s) for the cycle's step to end at a safe point.
STOP_CYCLE_WAIT_S = 30.0
# An acting state whose action failed without leaving it (Aborting) is retried this often.
ACTING_RETRY_S = 0.2
# The acting-state loop passes every acting_period_s while no action runs; a loop that
# has not passed for this long is stuck (real s).  An action may run for this long.
ACTING_IDLE_STALE_S = 0.3
ACTING_BUSY_STALE_S = 60.0
# close() waits this long (real s) for the interlock thread's last tick.
INTERLOCK_STOP_S = 10.0
# The belt's stop is confirmed when the drive reports zero speed within this (real s).
BELT_STOP_CONFIRM_S = 5.0

# Interlock latency under GIL contention: a busy Python thread holds the GIL
# for up to the switch interval (docs/supervisor-timing.md).
SWITCH_INTERVAL_S = 0.0005


class Timed:
    """Proxy that adds the wall time of every method call to ``book[bucket]``."""

    def __init__(self, target: Any, bucket: str, book: dict[str, float]) -> None:
        self._target, self._bucket, self._book = target, bucket, book

    def __getattr__(self, name: str) -> Any:
        value = getattr(self._target, name)
        if not callable(value):
            return value

        def timed(*args: Any, **kwargs: Any) -> Any:
            started = time.perf_counter()
            try:
                return value(*args, **kwargs)
            finally:
                self._book[self._bucket] += time.perf_counter() - started

        return timed


class FeedingBelt:
    """The cycle's belt: arrival runs the conveyor to the photo-eye's rising
    edge, where the drive stops it (the model photo is taken of a standing
    item; ``ConveyorDriver.run_to_photo_eye``); index is the driver's own."""

    def __init__(self, conveyor: Any, speed_mm_s: float) -> None:
        self.conveyor = conveyor
        self.speed_mm_s = speed_mm_s

    def wait_photo_eye(self, name: str, edge: str = "rising", timeout_s: float = 10.0) -> Any:
        try:
            if edge == "rising":
                return self.conveyor.run_to_photo_eye(name, self.speed_mm_s, timeout_s)
            self.conveyor.start(self.speed_mm_s)
            return self.conveyor.wait_photo_eye(name, edge, timeout_s)
        finally:
            self._stop()

    def _stop(self, retry_s: float = 2.0) -> None:
        """Stop the belt, retried for ``retry_s``: a belt left running carries
        the item past every station (the drive's own watchdog is the last resort)."""
        deadline = time.monotonic() + retry_s
        while True:
            try:
                self.conveyor.stop()
                self.conveyor.wait_stopped(5.0)
                return
            except KNOWN_ERRORS as err:
                if time.monotonic() > deadline:
                    raise
                log.warning("belt_stop_retry", error=str(err))
                time.sleep(0.05)

    def photo_eyes(self) -> dict[str, bool]:
        return self.conveyor.photo_eyes()

    def position_mm(self) -> float:
        """The belt's encoder position (the cycle's put-back checks it has not moved)."""
        return self.conveyor.status().position_mm

    def index(self, distance_mm: float, speed_mm_s: float, timeout_s: float) -> float:
        return self.conveyor.index(distance_mm, speed_mm_s, timeout_s)


class TimedPickCycle(PickCycle):
    """:class:`PickCycle` that keeps, per item, where its time went."""

    def __init__(self, *args: Any, book: dict[str, float], arm_times: Any,
                 observers: list[Callable[[str, dict[str, Any]], None]] | None = None, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.observers = observers if observers is not None else []
        self.book = book
        self.arm_times = arm_times
        self.item_times: dict[str, dict[str, float]] = {}
        #: item id -> the arm's last planned pick (world frame), for the records.
        self.picks: dict[str, Any] = {}

    def _pick(self, item_id: str, pose):
        try:
            return super()._pick(item_id, pose)
        finally:
            if getattr(self.arm, "last_pick", None) is not None:
                self.picks[item_id] = self.arm.last_pick

    def _totals(self) -> dict[str, float]:
        totals = dict(self.book)
        totals["planning"] = self.arm_times.planning_s
        totals["motion"] = self.arm_times.motion_s
        return totals

    def run_item(self, item_id: str):
        before, started = self._totals(), time.perf_counter()
        begin = getattr(self.arm, "begin_item", None)
        if begin is not None:
            begin()
        record = None
        try:
            record = super().run_item(item_id)
            return record
        except KNOWN_ERRORS as err:
            self._notify("error", error=err)
            raise
        finally:
            after = self._totals()
            spent = {key: after.get(key, 0.0) - before.get(key, 0.0) for key in after}
            spent["total"] = time.perf_counter() - started
            # Everything not inside a device call, a move or a recognition.
            waiting = sum(spent.get(k, 0.0) for k in ("belt", "io", "cameras", "motion", "sleep"))
            spent["overhead"] = spent["total"] - waiting - spent.get("vision", 0.0) - spent.get("planning", 0.0)
            previous = self.item_times.get(item_id)
            if previous:  # a resumed item: add up
                spent = {k: spent.get(k, 0.0) + previous.get(k, 0.0) for k in set(spent) | set(previous)}
            self.item_times[item_id] = spent
            if record is not None:
                self._notify("item", item=item_id, state=record.state.value, seconds=spent["total"])

    def _notify(self, kind: str, **event: Any) -> None:
        for observer in list(self.observers):
            try:
                observer(kind, event)
            except Exception as err:  # an observer (metrics) never stops the cycle
                log.warning("cycle_observer_failed", error=repr(err))


class ObservedVision:
    """The cycle's vision, telling ``observers`` every recognition's time and fitness."""

    def __init__(self, vision: Any, observers: list[Callable[[str, dict[str, Any]], None]]) -> None:
        self._vision, self._observers = vision, observers

    def __getattr__(self, name: str) -> Any:
        return getattr(self._vision, name)

    def recognize(self, item_id: str, left: Any, right: Any) -> Any:
        started = time.perf_counter()
        pose = self._vision.recognize(item_id, left, right)
        event = {"item": item_id, "seconds": time.perf_counter() - started, "fitness": float(pose.fitness),
                 "found": bool(pose.found), "pose": pose, "left": left, "right": right}
        for observer in list(self._observers):
            try:
                observer("recognition", event)
            except Exception as err:
                log.warning("cycle_observer_failed", error=repr(err))
        return pose


class CellController:
    """Owns ledger, devices, interlocks, machine, acting states, cycle and manual motion.

    See the module docstring.  ``devices=None``: a dry run; ``cycle=False``: devices only.
    :meth:`tick` runs one acting-state pass in the caller's thread (tests,
    single-step debugging); :meth:`start` runs it in the cell's own thread.
    """

    def __init__(self, config: CellConfig | None, devices: CellDevices | None, *, cycle: bool = True,
                 ledger_path: str | Path | None = None, photo_dir: str | Path | None = None, seed: int = 0,
                 speed_fraction: float | None = None, interlock_config: InterlockConfig | None = None,
                 acting_period_s: float = 0.01, machine: PackMLMachine | None = None) -> None:
        if cycle and (devices is None or not devices.has_cameras or devices.servo is None or config is None):
            raise ConfigError("the pick cycle needs the servo link, the model camera and the hand cameras")
        if cycle and ledger_path is None:
            raise ConfigError("the pick cycle needs the item ledger: drop --no-ledger (or run with --no-servo)")
        self.config = config
        self.devices = devices
        self.mode = "cell" if cycle else "devices" if devices is not None else "dry_run"
        self.ledger_path = Path(ledger_path) if ledger_path is not None else None
        self.photo_dir = Path(photo_dir) if photo_dir is not None else (
            Path(config.resolve(config.cycle.photo_dir)) if config is not None else None)
        self.seed = seed
        self.speed_fraction = (config.cycle.arm_speed_fraction if config is not None else 1.0) \
            if speed_fraction is None else speed_fraction
        self.interlock_config = interlock_config or InterlockConfig()
        self.acting_period_s = acting_period_s
        self.book: dict[str, float] = defaultdict(float)
        self.machine = machine or PackMLMachine(initial=State.STOPPED, mode=UnitMode.PRODUCTION)
        self.joints = tuple(config.arm_config().joint_names) if config is not None else JOINTS
        self.outputs = tuple(config.io.outputs) if config is not None else OUTPUTS
        #: Taught postures (``home``, ``observation``, …) of the site file beside the config, checked here.
        self.postures = load_postures(site_path(config), config.arm_config()) if config is not None else {}
        self._output_table = {name: False for name in self.outputs}  # dry run
        self.ledger: Ledger | None = None
        self.arm: Any = None
        self.vision: Any = None
        self.cycle: TimedPickCycle | None = None
        self.boxes: BoxAssigner | None = None
        #: The items' camera pictures for the panel (cell mode).
        self.pictures: Pictures | None = None
        self.worker: CycleWorker | None = None
        self.interlocks: InterlockLoop | None = None
        #: The interlocks' safe stop (with devices): what of it is not confirmed.
        self.safe_stop: SafeStop | None = None
        self.motion: ManualMotion | None = DryRunMotion(self.joints) if devices is None else None
        #: ``cellctl calibrate run`` (:class:`cellctl.cell.calibration_run.CalibrationRuns`), made at its first use.
        self.calibration: Any = None
        #: The last transition that stopped, held or suspended the machine (for the attention list).
        self.last_stop: Transition | None = None
        self._cycle_error_seen: tuple[str, int] | None = None  # (error, items done when it came)
        #: Why the current acting state could not complete ("" once it did).
        self.acting_error = ""
        self.actions: dict[State, Callable[[], None]] = {}
        if devices is not None:
            self.actions = {State.RESETTING: self._on_resetting, State.STOPPING: self._on_stopping,
                            State.ABORTING: self._on_aborting}
        self._removers: list[Callable[[], None]] = [self.machine.add_listener(self._on_transition)]
        self.recorder: TransitionRecorder | None = None
        self._acting_stop = threading.Event()
        self._acting_thread: threading.Thread | None = None
        self._acting_hang = threading.Event()
        self._acting_pass_s = time.monotonic()  # the acting loop's last pass
        self._acting_busy: State | None = None  # the acting state whose action runs
        self._opened = False
        self.recovered: list[str] = []
        #: ``observer(kind, event)`` for "item" (item, state, seconds), "recognition"
        #: (item, seconds, fitness, found, pose, left, right: the pair) and "error" (error):
        #: the daemon's metrics, the pictures (:mod:`cellctl.cell.pictures`).
        self.observers: list[Callable[[str, dict[str, Any]], None]] = []

    # -- life cycle --------------------------------------------------------------

    def start(self) -> "CellController":
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def _start(self) -> None:
        if self.ledger_path is not None:
            self.ledger = Ledger.open(self.ledger_path)
            self.recovered = [r.item_id for r in self.ledger.recover()]
            if self.recovered:
                log.warning("items_need_attention_after_restart", items=self.recovered)
            # Commits from its own thread: no fsync inside a command or an interlock tick.
            self.recorder = TransitionRecorder(self.ledger).start()
            self._removers.append(self.machine.add_listener(self.recorder))
        d = self.devices
        if d is not None:
            # A busy pure-Python thread may hold the GIL for the switch interval (5 ms by
            # default): 0.5 ms keeps the 5 ms interlock tick on time (docs/supervisor-timing.md).
            sys.setswitchinterval(SWITCH_INTERVAL_S)
            self._opened = True
            d.open()
            if self.mode == "cell":
                d.io.set_output("compressor", True)
                self._start_cycle_parts()
            self._removers.append(self.machine.add_guard(self._refuse_start_while_pads_hold))
            request_sto = ((lambda: d.io.set_output(STO_REQUEST_OUTPUT, True))
                           if STO_REQUEST_OUTPUT in self.outputs else None)
            self.safe_stop = SafeStop(d.servo.quick_stop if d.servo is not None else None, d.conveyor.stop,
                                      request_quick_stop=d.servo.request_quick_stop if d.servo is not None else None,
                                      request_sto=request_sto)
            self.interlocks = InterlockLoop(
                self.machine, InterlockLogic(self.interlock_config),
                lambda: IoSnapshot.from_inputs(d.io.read_inputs()), self.safe_stop,
                clock=d.clock.now,  # pressure_stable_s in plant seconds
            ).start()
            if d.servo is not None:
                home = self.postures.get("home")
                self.motion = _link_motion(self.config, d.servo, home.joints_deg if home is not None else None)
        self._acting_stop.clear()
        self._acting_thread = threading.Thread(target=self._acting_loop, name="cellctl-acting", daemon=True)
        self._acting_thread.start()
        if self.cycle is not None:
            self.worker = CycleWorker(self.cycle).start()
        log.info("cell_started", mode=self.mode, ledger=str(self.ledger_path), recovered=self.recovered)

    def _start_cycle_parts(self) -> None:
        from cellctl.cell.arm import MotionArm
        from cellctl.cell.vision import RetryingVision
        from cellctl.kinematics.ik import Pa10Kinematics

        d, cycle_config = self.devices, self.config.cycle
        background = self._belt_background()
        calibration = self.config.camera_calibration()
        kin = Pa10Kinematics(self.config.arm_config())
        self.arm = MotionArm(d.servo, kin, cycle_config, speed_fraction=self.speed_fraction)
        self.vision = vision = RetryingVision(calibration, background, self.photo_dir, seed=self.seed,
                                              belt_direction_px=cycle_config.belt_direction_in_model_image,
                                              worker=cycle_config.recognition == "worker",
                                              timeout_s=cycle_config.recognition_timeout_s).start()
        book = self.book
        self.pictures = Pictures(vision.cameras, self.ledger)
        self.observers.append(self.pictures.on_cycle_event)
        self.boxes = box_assigner(cycle_config, taken=self.ledger.boxes_in_use())
        self.cycle = TimedPickCycle(
            ledger=self.ledger, machine=self.machine,
            belt=Timed(FeedingBelt(d.conveyor, cycle_config.belt_speed_mm_s), "belt", book),
            io=Timed(d.io, "io", book), model_camera=Timed(d.model_camera, "cameras", book),
            stereo=Timed(d.stereo, "cameras", book),
            vision=Timed(ObservedVision(vision, self.observers), "vision", book), arm=self.arm,
            config=cycle_settings(cycle_config), box_for=self.boxes, sleep=self._timed_sleep,
            book=book, arm_times=self.arm.times, observers=self.observers,
        )

    def stop_cycle(self, reason: str = "controller closing") -> None:
        """Stop the machine (if running) and the cycle worker; the rest keeps running."""
        machine = self.machine
        if machine.state not in (State.STOPPED, State.ABORTED, State.ABORTING, State.STOPPING):
            try:
                machine.command(Command.STOP, source="controller", reason=reason)
            except SupervisorError as err:
                log.info("stop_cycle_stop_refused", error=str(err))
        if self.worker is not None:
            try:
                self.worker.stop(30.0)
            except SupervisorError as err:
                log.error("cycle_worker_stuck", error=str(err))
            self.worker = None

    def controlled_stop(self, timeout_s: float = 40.0) -> str:
        """The service's shutdown: Stop (Abort if refused), wait for Stopped or Aborted, then
        the belt stopped and the outputs in their safe state; returns the final state's title."""
        machine = self.machine
        if machine.state not in (State.STOPPED, State.ABORTED, State.STOPPING, State.ABORTING, State.CLEARING):
            try:
                machine.command(Command.STOP, source="shutdown", reason="service stopping")
            except SupervisorError as err:  # refused: abort instead, never stay running
                log.error("stop_refused_at_shutdown_aborting", error=str(err))
                machine.command(Command.ABORT, source="shutdown", reason="service stopping")
        deadline = time.monotonic() + timeout_s
        while machine.state not in (State.STOPPED, State.ABORTED) and time.monotonic() < deadline:
            if not self._acting_loop_runs():
                self.tick()  # not started, dead or stuck: complete the acting states here
            machine.wait_change(machine.sequence, 0.01)
        if self.devices is not None:
            self._stop_belt()
            self.devices.outputs_safe()
        self._output_table = dict.fromkeys(self._output_table, False)
        return machine.state.title

    def close(self) -> None:
        """Stop everything in reverse order; safe to call twice."""
        self.stop_cycle()
        if self.vision is not None:
            self.vision.close()  # the recognition worker process
        if self.calibration is not None:
            self.calibration.close()
        if self.motion is not None:
            try:
                self.motion.close()
            except Exception as err:
                log.error("manual_motion_close_failed", error=repr(err))
        self._acting_stop.set()
        if self._acting_thread is not None:
            self._acting_thread.join(5.0)
            self._acting_thread = None
        if self.interlocks is not None:
            try:  # a tick may be inside a slow read or a retried stop (a silent device)
                self.interlocks.stop(INTERLOCK_STOP_S)
            except SupervisorError as err:  # close the rest anyway; the thread is a daemon thread
                log.error("interlock_loop_stuck_at_close", error=str(err))
            self.interlocks.close()
            self.interlocks = None
        if self._opened and self.devices is not None:
            try:
                if self.devices.servo is not None:
                    self.devices.servo.stop_stream()
                if self.mode == "cell":
                    self.devices.io.set_valves((1, 2, 3, 4), False)
            except Exception as err:
                log.warning("cell_outputs_on_close", error=str(err))
        if self.devices is not None:
            self.devices.close()
        self._opened = False
        for remove in reversed(self._removers):
            remove()
        self._removers = []
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None
        if self.ledger is not None:
            self.ledger.close()
            self.ledger = None

    def __enter__(self) -> "CellController":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- supervision -------------------------------------------------------------

    def tick(self) -> bool:
        """One acting-state pass: run the current acting state's action and complete it.

        Returns True when a state was completed.  A failed action is in
        :attr:`acting_error` until its state completes."""
        state = self.machine.state
        done = run_acting_state(self.machine, self.actions, source="cell", on_error=self._acting_failed)
        if done or self.machine.state is not state:
            self.acting_error = ""
        return done

    def supervise(self) -> None:
        """The supervisor's check (the daemon feeds the watchdog only after it passed):
        SupervisorError naming the thread of the cell that died, or the acting-state
        loop when it has not passed for ``ACTING_IDLE_STALE_S`` (no action running)
        or has run one action for ``ACTING_BUSY_STALE_S``."""
        dead = self.threads_alive()
        if dead:
            raise SupervisorError(f"the {dead} thread of the cell died")
        if self._acting_thread is None:
            return
        age = time.monotonic() - self._acting_pass_s
        busy = self._acting_busy
        if busy is None and age > ACTING_IDLE_STALE_S:
            raise SupervisorError(f"the acting-state loop has not run for {age:.1f} s")
        if busy is not None and age > ACTING_BUSY_STALE_S:
            raise SupervisorError(f"the {busy.title} action has run for {age:.0f} s")

    def _acting_loop_runs(self) -> bool:
        try:
            self.supervise()
        except SupervisorError:
            return False
        return self._acting_thread is not None

    def hang(self) -> None:
        """Test hook (``cellctl daemon`` with CELLCTL_TEST_HOOKS=1, SIGUSR1): the acting-state
        loop stops passing until close, as a deadlocked one would."""
        self._acting_hang.set()

    def threads_alive(self) -> str:
        """"" while the interlock, acting-state and cycle threads all run; else the dead one."""
        if self.interlocks is not None and not self.interlocks.alive:
            return "interlocks"
        if self._acting_thread is not None and not self._acting_thread.is_alive():
            return "acting states"
        if self.worker is not None and not self.worker.alive:
            return "cycle"
        return ""

    # -- operation -------------------------------------------------------------

    def command(self, command: Command | str, *, source: str = "operator", reason: str = "") -> State:
        """A PackML command; everything but Stop and Abort is refused while manual motion runs."""
        cmd = Command.parse(command)
        if cmd not in (Command.STOP, Command.ABORT):
            self._refuse_during_manual_motion(cmd.title)
        return self.machine.command(cmd, source=source, reason=reason)

    def set_mode(self, mode: UnitMode | str, *, source: str = "operator") -> UnitMode:
        self._refuse_during_manual_motion(f"mode {mode}")
        return self.machine.set_mode(UnitMode.parse(mode), source=source)

    def estop(self, reason: str = "E-stop from the control API") -> None:
        """Quick stop first (the drives never wait for the machine), manual motion aborted,
        then Abort unless already aborting; the quick stop's error is raised after the Abort."""
        failure: BaseException | None = None
        try:
            if self.devices is not None and self.devices.servo is not None:
                self.devices.servo.quick_stop()
        except Exception as err:
            failure = err
        if self.motion is not None:
            try:
                self.motion.abort()  # no further homing group, no jog restart
            except Exception as err:
                log.error("manual_motion_abort_failed", error=str(err))
        if self.machine.state not in (State.ABORTING, State.ABORTED):
            self.machine.command(Command.ABORT, source="estop", reason=reason)
        if failure is not None:
            raise failure

    def start_production(self, timeout_s: float = 30.0) -> None:
        """Production mode, Reset (from Stopped/Complete, Clear first from Aborted), Start."""
        m = self.machine
        deadline = time.monotonic() + timeout_s
        if m.state is State.ABORTED:
            m.command(Command.CLEAR, source="controller")
            m.wait_for((State.STOPPED,), max(0.1, deadline - time.monotonic()))
        if m.mode is not UnitMode.PRODUCTION:
            m.set_mode(UnitMode.PRODUCTION, source="controller")
        if m.state in (State.STOPPED, State.COMPLETE):
            self._command_when_accepted(Command.RESET, deadline, timeout_s)
        state = m.wait_for((State.IDLE, State.ABORTED), max(0.1, deadline - time.monotonic()))
        if state is not State.IDLE:
            raise SupervisorError(f"reset did not reach Idle (machine in {state.title})")
        self._command_when_accepted(Command.START, deadline, timeout_s)
        state = m.wait_for((State.EXECUTE, State.ABORTED, State.STOPPED), max(0.1, deadline - time.monotonic()))
        if state is not State.EXECUTE:
            raise SupervisorError(f"Start did not reach Execute (machine in {state.title})")

    def _command_when_accepted(self, command: Command, deadline: float, timeout_s: float) -> None:
        """Issue ``command``, retried while the interlocks refuse it for a passing
        reason (inputs not read yet, air pressure not yet stable)."""
        while True:
            try:
                self.machine.command(command, source="controller")
                return
            except SupervisorError as err:
                if time.monotonic() > deadline:
                    raise SupervisorError(f"{command.title} refused for {timeout_s:g} s: {err}") from err
                time.sleep(0.05)

    # -- manual motion and outputs ----------------------------------------------

    def home(self, joint: str | None, done: Done) -> None:
        self.machine.require_manual_motion("homing")
        self._manual("homing").home([joint] if joint else None, done)

    def step_joint(self, joint: str, step_deg: float, done: Done) -> None:
        self.machine.require_manual_motion("jogging")
        self._manual("jogging").step_joint(joint, step_deg, done)

    def jog_joint(self, joint: str, speed_deg_s: float) -> None:
        self.machine.require_manual_motion("jogging")
        self._manual("jogging").jog_joint(joint, speed_deg_s)

    def step_cartesian(self, axis: str, step: float, frame: str, done: Done) -> None:
        self.machine.require_manual_motion("jogging")
        self._manual("jogging").step_cartesian(axis, step, frame, done)

    def jog_stop(self) -> None:
        """Ending a jog is always allowed."""
        if self.motion is not None:
            self.motion.jog_stop()

    def teach(self, name: str) -> dict[str, Any]:
        """Store the arm's current posture as ``name`` in the site file (Maintenance or Manual,
        every joint homed, no motion running); returns the posture, its old value and the file."""
        from cellctl.config.taught import teach

        self.machine.require_manual_motion("teaching")
        if self.config is None:
            raise SupervisorError("teaching needs the cell configuration (--config): the site file lies beside it")
        status = self.motion_status()
        homed = status.get("homed") or {}
        unhomed = [joint for joint, ok in homed.items() if not ok]
        if not homed or unhomed:
            raise SupervisorError(f"teach {name} refused: joints not homed ({', '.join(unhomed) or 'no arm'}); "
                                  "their positions are not referenced: `cellctl home --all` first")
        if status.get("motion", "idle") != "idle":
            raise SupervisorError(f"teach {name} refused while the arm moves ({status.get('motion')})")
        home = None
        if name == "home" and isinstance(self.motion, LinkMotion):
            from cellctl.cell.manual import home_posture_deg
            from cellctl.motion.workspace import Workspace

            kin = self.motion.kin  # checked as at start-up, before the site file is written
            try:
                home = home_posture_deg(self.config.cycle, kin, Workspace(kin), status["joints_deg"])
            except ConfigError as err:
                raise SupervisorError(f"teach home refused: {err}") from err
        path = site_path(self.config)
        old, new = teach(path, name, status["joints_deg"], self.config.arm_config())
        self.postures[name] = new
        if home is not None:
            self.motion.set_home_posture(home)  # the next homing ends there
        log.info("posture_taught", posture=name, joints_deg=new.joints_deg,
                 old=old.joints_deg if old is not None else None, site_file=str(path))
        return {"posture": name, "site_file": str(path), "new": new.joints_deg,
                "old": old.joints_deg if old is not None else None}

    def calibrate_run(self, request: Any, done: Done) -> str:
        """Start ``cellctl calibrate run`` (:mod:`cellctl.cell.calibration_run`); returns the run's id."""
        return self._calibration_runs().start(request, done)

    def calibration_status(self) -> dict[str, Any] | None:
        """The last calibration run's progress and result (None: none since the start)."""
        return self.calibration.status() if self.calibration is not None else None

    def calibrate_install(self, run_id: str) -> dict[str, Any]:
        """Install a finished run's cameras.yaml (the old file kept as a backup)."""
        return self._calibration_runs().install(run_id)

    def _calibration_runs(self) -> Any:
        from cellctl.cell.calibration_run import CalibrationRuns

        if self.calibration is None:
            if not isinstance(self.motion, LinkMotion) or self.devices is None or self.devices.stereo is None:
                raise SupervisorError("calibrate run needs the servo link and the hand cameras "
                                      "(a cell started with cameras and servo)")
            self.calibration = CalibrationRuns(
                motion=self.motion, stereo=self.devices.stereo, kin=self.motion.kin, workspace=self.motion.workspace,
                cameras_file=Path(self.config.resolve(self.config.cameras.calibration)),
                runs_folder=self.photo_dir / "calibration", require_manual_motion=self.machine.require_manual_motion)
        return self.calibration

    def motion_status(self) -> dict[str, Any]:
        """``homed``, ``joints_deg``, ``motion`` … of the manual-motion layer ({} without one)."""
        return self.motion.status() if self.motion is not None else {}

    def force_output(self, name: str, on: bool) -> None:
        self.machine.require_manual_motion("forcing outputs")
        if name not in self.outputs:
            raise SupervisorError(f"unknown output {name!r}; outputs are {', '.join(self.outputs)}")
        if self.devices is not None:
            self.devices.io.set_output(name, bool(on))
        self._output_table[name] = bool(on)

    def read_io(self) -> dict[str, Any]:
        if self.devices is not None:
            return {**self.devices.read_io(), "dry_run": False}
        return {"outputs": dict(self._output_table), "dry_run": True}

    def _manual(self, what: str) -> ManualMotion:
        if self.calibration is not None and self.calibration.running:
            raise SupervisorError(f"{what} refused while `cellctl calibrate run` moves the arm; "
                                  "wait for it, or `cellctl abort`")
        if self.motion is None:
            raise SupervisorError(f"{what} refused: the servo link is not connected (the cell runs with --no-servo)")
        return self.motion

    def _refuse_during_manual_motion(self, what: str) -> None:
        """The cycle and a manual motion would both stream to the drives."""
        if self.calibration is not None and self.calibration.running:
            raise SupervisorError(f"{what} refused while `cellctl calibrate run` moves the arm; "
                                  "wait for it, or `cellctl abort`")
        if self.motion is None:
            return
        activity = self.motion.status().get("motion", "idle")
        if activity != "idle":
            raise SupervisorError(f"{what} refused while manual motion runs ({activity}); "
                                  "wait for it, `cellctl jog stop`, or `cellctl estop`")

    # -- items and boxes -----------------------------------------------------------

    def resolve_item(self, item_id: str, outcome: str, note: str) -> None:
        """The operator's decision for an item that needs attention (ledger ``resolve``)."""
        if self.ledger is None:
            raise SupervisorError("this cell runs without the item ledger")
        if outcome not in ("placed", "rejected"):
            raise SupervisorError(f"outcome {outcome!r} is not one of placed, rejected")
        try:
            self.ledger.resolve(item_id, outcome, note)
        except CellError as err:  # unknown item, or not one that needs attention
            raise SupervisorError(str(err)) from err

    def item_history(self, item_id: str) -> dict[str, Any]:
        """One item as ``items`` shows it, with its ``events`` (state changes), ``steps`` and
        ``recognitions`` from the ledger, oldest first."""
        if self.ledger is None:
            raise SupervisorError("this cell runs without the item ledger")
        try:
            record = self.ledger.item(item_id)
            return {**record.as_dict(), "events": self.ledger.item_events(item_id),
                    "steps": [asdict(s) for s in self.ledger.steps(item_id)],
                    "recognitions": [asdict(r) for r in self.ledger.recognitions(item_id)]}
        except CellError as err:  # unknown item
            raise SupervisorError(str(err)) from err

    def picture(self, item_id: str, kind: str) -> dict[str, Any]:
        """What the cameras saw of an item, drawn (:class:`~cellctl.cell.pictures.Pictures`)."""
        if self.pictures is None:
            raise SupervisorError("this cell runs without the pick cycle (no camera pictures)")
        return self.pictures.picture(item_id, kind)

    def cycle_status(self) -> dict[str, Any] | None:
        """The pick cycle's figures (cell mode), else None.

        ``item`` and ``step``: the item the cycle works on and its step (the ledger's
        newest item that is not final; None between items).  ``last_error``: the cycle's
        last failure while it still holds, '' once an item was finished after it."""
        if self.mode != "cell":
            return None
        item, step = self._cycle_item()
        return {
            "state": self.machine.state.title,
            "mode": self.machine.mode.title,
            "item": item,
            "step": step,
            "last_error": self.cycle_error(),
            "items_done": self.worker.items_done if self.worker else 0,
            "boxes": self.boxes_status(),
        }

    def cycle_error(self) -> str:
        """The pick cycle's last failure, '' once the cycle finished an item after it."""
        worker = self.worker
        if worker is None or not worker.last_error:
            return ""
        seen = self._cycle_error_seen
        if seen is None or seen[0] != worker.last_error:
            # First seen now: the items finished so far came before it (the cycle aborted).
            seen = self._cycle_error_seen = (worker.last_error, worker.items_done)
        return "" if worker.items_done > seen[1] else worker.last_error

    def _cycle_item(self) -> tuple[str | None, str | None]:
        if self.ledger is None:
            return None, None
        try:
            recent = self.ledger.items(limit=3)
        except KNOWN_ERRORS:
            return None, None
        for record in reversed(recent):
            if not record.state.is_final:
                return record.item_id, record.current_step or record.state.value
        return None, None

    # States in which the rack may be emptied: the cycle is not running.
    BOX_EXCHANGE_STATES = (State.STOPPED, State.IDLE, State.ABORTED, State.COMPLETE)

    def boxes_status(self) -> dict[str, Any] | None:
        """The box set in the rack: its number, the boxes given and the free ones."""
        if self.boxes is None or self.ledger is None:
            return None
        free = self.boxes.free()
        return {"box_set": self.ledger.box_set, "total": len(self.boxes.boxes),
                "in_use": len(self.boxes.boxes) - len(free), "free": free}

    def exchange_boxes(self, note: str) -> int:
        """The operator shipped the full boxes and put empty ones in the rack.

        Only while the cycle is not running (Stopped, Idle, Aborted, Complete) and no
        item is in the pads or on its way to a box; recorded in the ledger (a new box
        set), after which every box is free again.  Returns the new set's number."""
        if self.boxes is None or self.ledger is None:
            raise SupervisorError("this cell runs without the pick cycle (no boxes to exchange)")
        state = self.machine.state
        if state not in self.BOX_EXCHANGE_STATES:
            allowed = ", ".join(s.title for s in self.BOX_EXCHANGE_STATES)
            raise SupervisorError(f"boxes can be exchanged only while the cell is {allowed}, not {state.title}: "
                                  "`cellctl stop` first")
        try:
            number = self.ledger.exchange_boxes(note)
        except CellError as err:
            raise SupervisorError(str(err)) from err
        self.boxes.exchange(self.ledger.boxes_in_use())
        log.info("boxes_exchanged", box_set=number)
        return number

    def unconfirmed_stops(self) -> dict[str, str]:
        """What was asked to stop and has not confirmed it: the interlocks' safe stop
        ("drives", "belt", "sto request") and an Aborting that cannot complete ("abort")."""
        out = dict(self.safe_stop.unconfirmed) if self.safe_stop is not None else {}
        error = self.acting_error
        if error and self.machine.state is State.ABORTING:
            out["abort"] = error
        return out

    def drive_faults(self) -> dict[str, str]:
        """Drives that report a fault: name -> "fault code 0x…" (for the operator)."""
        if self.devices is None or self.devices.servo is None:
            return {}
        faults = {}
        for name, state in self.devices.servo.states().items():
            if not state.connected:
                faults[name] = "no heartbeat: the drive does not answer on the bus"
            elif state.fault_code or state.power_state.name == "FAULT":
                faults[name] = (f"0x{state.fault_code:04X} {state.fault_text}"
                                if state.fault_code and not state.fault_text.startswith("error code")
                                else state.fault_text if state.fault_code else "fault")
        return faults

    def final_items(self) -> list:
        return self.ledger.items(states=(ItemState.PLACED, ItemState.REJECTED, ItemState.NEEDS_ATTENTION))

    # -- internals ---------------------------------------------------------------

    def _belt_background(self) -> Any:
        """The empty belt under the model camera, for the photo models.

        After a restart an item may still lie at the model station: then the
        last background taken on an empty belt (kept in ``photo_dir``) is used,
        not a photo with the item in it (every model would be cut against it)."""
        import cv2

        from cellctl.supervisor.cycle import CycleSettings
        from cellctl.supervisor.vision_adapter import _write_atomically

        saved = self.photo_dir / "background.png"
        eye = CycleSettings().arrival_photo_eye
        try:
            occupied = bool(self.devices.conveyor.photo_eyes()[eye])
        except (*KNOWN_ERRORS, KeyError) as err:
            log.warning("background_eye_unreadable", error=str(err))
            occupied = True
        if occupied and saved.is_file():
            image = cv2.imread(str(saved), cv2.IMREAD_COLOR)
            if image is not None:
                log.warning("background_from_file", reason=f"an item lies in the {eye} beam", path=str(saved))
                return image
        if occupied:
            # A photo with the item in it would become every model's background (the item
            # then "differs from nothing"): refuse to start instead of failing each item.
            raise SupervisorError(f"an item lies in the {eye} photo-eye beam under the model camera and no "
                                  f"empty-belt background is saved ({saved}): take it off the belt and start again")
        frame = self.devices.model_camera.grab()
        ok, encoded = cv2.imencode(".png", getattr(frame, "image", frame))
        if ok:
            self.photo_dir.mkdir(parents=True, exist_ok=True)
            _write_atomically(saved, encoded.tobytes())
        return frame

    def _timed_sleep(self, seconds: float) -> None:
        started = time.perf_counter()
        time.sleep(seconds)
        self.book["sleep"] += time.perf_counter() - started

    def _acting_loop(self) -> None:
        m = self.machine
        while not self._acting_stop.is_set():
            if self._acting_hang.is_set():
                log.warning("test_hook_acting_loop_hangs")
                self._acting_stop.wait()
                return
            self._acting_pass_s = time.monotonic()
            sequence = m.sequence
            if m.state.is_acting and m.state is not State.EXECUTE:
                self._acting_busy = m.state
                try:
                    self.tick()
                finally:
                    self._acting_busy = None
                    self._acting_pass_s = time.monotonic()
                if m.sequence == sequence:  # not completed (an Aborting not confirmed): retry later
                    self._acting_stop.wait(ACTING_RETRY_S)
                continue
            m.wait_change(sequence, self.acting_period_s)

    def _acting_failed(self, state: State, error: BaseException) -> None:
        self.acting_error = f"{state.title}: {error}"

    def _on_transition(self, transition: Transition) -> None:
        if transition.to_state in (State.ABORTING, State.STOPPING, State.HOLDING, State.SUSPENDING):
            self.last_stop = transition
            if transition.source == "cycle" and self.worker is not None:
                self._cycle_error_seen = (transition.reason, self.worker.items_done)
            # Abort quick-stops whatever streams; Stopping ends only a manual motion (the
            # cycle's own move of the item in the pads runs to its box, see _on_stopping).
            stop_motion = transition.to_state is State.ABORTING or (
                transition.to_state is State.STOPPING and self.motion is not None and self.motion.active())
            if self.calibration is not None:  # no further pose of a calibration run
                self.calibration.stop(f"the machine went to {transition.to_state.title}")
            if stop_motion and self.motion is not None:
                try:
                    self.motion.abort()
                except Exception as err:
                    log.error("manual_motion_abort_failed", error=str(err))

    def _refuse_start_while_pads_hold(self, state: State, command: Command) -> str | None:
        """Start is refused while a vacuum switch still reports a held item.

        After an abort with an item in the pads (the valves stay open on
        E-stop so it is not dropped), a new cycle would descend onto the next
        item with the old one still hanging there; the operator releases it
        first (Manual mode, valves off / blow-off over the reject lane).
        """
        if command is not Command.START:
            return None
        blocker = self.cycle.item_in_arrival_beam() if self.cycle is not None else None
        if blocker is not None:
            try:
                blocked = self.devices.conveyor.photo_eyes()[self.cycle.config.arrival_photo_eye]
            except KNOWN_ERRORS as err:
                return f"cannot read the photo-eyes before Start: {err}"
            if blocked:
                return (f"item {blocker} (needs attention) lies in the model station's photo-eye beam: "
                        "take it off the belt and resolve it before Start")
        try:
            vacuum = self.devices.io.read_inputs().vacuum
        except KNOWN_ERRORS as err:
            return f"cannot read the vacuum switches before Start: {err}"
        held = [str(pad) for pad, on in enumerate(vacuum, start=1) if on]
        if held and self.ledger is not None and self.ledger.items(states=(ItemState.HELD,)):
            return None  # the ledger's held item: Start resumes its place step
        if held:
            return (f"pad(s) {', '.join(held)} still hold an item: release it (valves off, blow-off) "
                    "and put it aside before Start")
        return None

    def _stop_belt(self) -> None:
        """Stop the belt and confirm it: the drive reports zero speed (DriverError otherwise)."""
        conveyor = self.devices.conveyor
        conveyor.stop()
        conveyor.wait_stopped(BELT_STOP_CONFIRM_S)

    def _on_resetting(self) -> None:
        d = self.devices
        if STO_REQUEST_OUTPUT in self.outputs:
            d.io.set_output(STO_REQUEST_OUTPUT, False)  # the escalated safe stop's STO request released
        d.io.set_output("compressor", True)
        if d.conveyor.faults():
            d.conveyor.reset_fault()
        if d.servo is not None:
            states = d.servo.states()
            if any(s.fault_code or s.power_state.name == "FAULT" for s in states.values()):
                d.servo.fault_reset()
            d.servo.enable(timeout_s=5.0)

    def _on_stopping(self) -> None:
        if self.worker is not None and not self.worker.wait_at_rest(STOP_CYCLE_WAIT_S):
            raise SupervisorError(f"the pick cycle did not reach a safe point within {STOP_CYCLE_WAIT_S:g} s")
        self._stop_belt()
        self.devices.outputs_safe()

    def _on_aborting(self) -> None:
        """Quick stop and belt stop, both tried; raises (the machine stays in Aborting) unless
        both are confirmed.  The valves of a held item stay open (the interlock rule)."""
        d = self.devices
        errors = []
        actions = [("quick stop", d.servo.quick_stop)] if d.servo is not None else []
        for name, action in actions + [("belt stop", self._stop_belt)]:
            try:
                action()
            except Exception as err:  # any failure of a stop is "not confirmed"
                errors.append(f"{name} not confirmed: {err}")
        if errors and actions and errors[0].startswith("quick stop") and STO_REQUEST_OUTPUT in self.outputs:
            try:  # the next layer: the coupler's STO request
                d.io.set_output(STO_REQUEST_OUTPUT, True)
            except Exception as err:
                errors.append(f"STO request not confirmed: {err}")
        if errors:
            raise SupervisorError("; ".join(errors))


def _link_motion(config: CellConfig | None, link: Any, taught_home: dict[str, float] | None = None) -> LinkMotion:
    from cellctl.cell.manual import home_posture_deg
    from cellctl.kinematics.ik import Pa10Kinematics
    from cellctl.motion.workspace import Workspace

    kin = Pa10Kinematics(config.arm_config())
    workspace = Workspace(kin)
    home = home_posture_deg(config.cycle, kin, workspace, taught_home)
    return LinkMotion(link, kin, workspace, home_posture_deg=home, home_speed_fraction=config.cycle.home_speed_fraction)
