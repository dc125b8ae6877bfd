"""The cell controller: PackML machine, interlocks, pick cycle and ledger on
the real drivers, started and stopped in order.

Start order (:meth:`CellController.start`): ledger (recover items caught
mid-cycle by a restart) → devices (cameras, servo link) → the empty belt's
background photo for the photo models → machine + transition recorder →
interlock loop (5 ms, E-stop/door → quick stop + conveyor stop at once) →
acting-state loop (Resetting, Aborting, … actions) → cycle worker.
:meth:`close` stops them in the reverse order.

Acting states (:func:`~cellctl.supervisor.packml.run_acting_state`):
Resetting switches the compressor on, clears drive and conveyor faults and
enables the drives; Stopping/Aborting stop the belt and (Aborting) quick-stop
the drives; the others have no action.  :meth:`start_production` selects
Production, resets and starts (Start is retried while the interlocks refuse
it because the air pressure is not yet stable).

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
from pathlib import Path
from typing import Any, Callable

from cellctl.config.cell import CellConfig
from cellctl.errors import CellError, SupervisorError
from cellctl.kinematics.ik import Pa10Kinematics
from cellctl.ledger import ItemState, Ledger
from cellctl.ledger.recorder import TransitionRecorder
from cellctl.logs import get_logger
from cellctl.supervisor.cycle import CycleWorker, PickCycle
from cellctl.supervisor.interlocks import InterlockConfig, InterlockLogic, InterlockLoop, IoSnapshot, device_outputs
from cellctl.supervisor.packml import Command, PackMLMachine, State, UnitMode, run_acting_state
from cellctl.cell.arm import MotionArm
from cellctl.cell.devices import CellDevices
from cellctl.cell.settings import BoxAssigner, supervisor_cycle_config
from cellctl.cell.vision import RetryingVision

log = get_logger("cell.controller")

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
            except CellError as err:
                if time.monotonic() > deadline:
                    raise
                log.warning("belt_stop_retry", error=str(err))
                time.sleep(0.05)

    def photo_eyes(self) -> dict[str, bool]:
        return self.conveyor.photo_eyes()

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
        except CellError as err:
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
                 "found": bool(pose.found)}
        for observer in list(self._observers):
            try:
                observer("recognition", event)
            except Exception as err:
                log.warning("cycle_observer_failed", error=repr(err))
        return pose


class CellController:
    """Owns machine, interlocks, cycle worker and ledger; see the module docstring."""

    def __init__(self, config: CellConfig, devices: CellDevices, *, ledger_path: str | Path | None = None,
                 photo_dir: str | Path | None = None, seed: int = 0, speed_fraction: float | None = None,
                 interlock_config: InterlockConfig | None = None, acting_period_s: float = 0.01) -> None:
        self.config = config
        self.devices = devices
        self.ledger_path = Path(ledger_path or config.resolve(config.cycle.ledger))
        self.photo_dir = Path(photo_dir or config.resolve(config.cycle.photo_dir))
        self.seed = seed
        self.speed_fraction = config.cycle.arm_speed_fraction if speed_fraction is None else speed_fraction
        self.interlock_config = interlock_config or InterlockConfig()
        self.acting_period_s = acting_period_s
        self.book: dict[str, float] = defaultdict(float)
        self.machine: PackMLMachine | None = None
        self.ledger: Ledger | None = None
        self.arm: MotionArm | None = None
        self.cycle: TimedPickCycle | None = None
        self.boxes: BoxAssigner | None = None
        self.worker: CycleWorker | None = None
        self.interlocks: InterlockLoop | None = None
        self._recorder: TransitionRecorder | None = None
        self._remove_recorder: Callable[[], None] | None = None
        self._acting_stop = threading.Event()
        self._acting_thread: threading.Thread | None = None
        self._opened = False
        self.recovered: list[str] = []
        #: ``observer(kind, event)`` for "item" (item, state, seconds), "recognition"
        #: (item, seconds, fitness, found) and "error" (error): the daemon's metrics.
        self.observers: list[Callable[[str, dict[str, Any]], None]] = []

    # -- life cycle --------------------------------------------------------------

    def start(self) -> "CellController":
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        try:
            self._start()
        except BaseException:
            self.close()
            raise
        return self

    def _start(self) -> None:
        d = self.devices
        cycle_config = self.config.cycle
        self.ledger = Ledger.open(self.ledger_path)
        self.recovered = [r.item_id for r in self.ledger.recover()]
        d.open()
        self._opened = True
        d.io.set_output("compressor", True)
        background = self._belt_background()
        calibration = self.config.camera_calibration()
        kin = Pa10Kinematics(self.config.arm_config())
        self.arm = MotionArm(d.servo, kin, cycle_config, speed_fraction=self.speed_fraction)
        self.vision = vision = RetryingVision(calibration, background, self.photo_dir, seed=self.seed,
                                              belt_direction_px=cycle_config.belt_direction_in_model_image)
        book = self.book
        self.boxes = boxes = BoxAssigner([b.name for b in cycle_config.boxes], cycle_config.orders,
                                         taken=self.ledger.boxes_in_use())
        self.machine = PackMLMachine(initial=State.STOPPED, mode=UnitMode.PRODUCTION)
        self._remove_pad_guard = self.machine.add_guard(self._refuse_start_while_pads_hold)
        self._recorder = TransitionRecorder(self.ledger).start()
        self._remove_recorder = self.machine.add_listener(self._recorder)
        self.cycle = TimedPickCycle(
            ledger=self.ledger, machine=self.machine,
            belt=Timed(FeedingBelt(d.conveyor, cycle_config.belt_speed_mm_s), "belt", book),
            io=Timed(d.io, "io", book), model_camera=Timed(d.model_camera, "cameras", book),
            stereo=Timed(d.stereo, "cameras", book),
            vision=Timed(ObservedVision(vision, self.observers), "vision", book), arm=self.arm,
            config=supervisor_cycle_config(cycle_config), box_for=boxes, sleep=self._timed_sleep,
            book=book, arm_times=self.arm.times, observers=self.observers,
        )
        self.interlocks = InterlockLoop(
            self.machine, InterlockLogic(self.interlock_config),
            lambda: IoSnapshot.from_inputs(d.io.read_inputs()),
            device_outputs(d.servo.quick_stop, d.conveyor.stop),
            clock=d.clock.now,  # pressure_stable_s in plant seconds
        ).start()
        self._acting_stop.clear()
        self._acting_thread = threading.Thread(target=self._acting_loop, name="cellctl-acting", daemon=True)
        self._acting_thread.start()
        self.worker = CycleWorker(self.cycle).start()
        log.info("cell_started", ledger=str(self.ledger_path), recovered=self.recovered)

    def stop_cycle(self, reason: str = "controller closing") -> None:
        """Stop the machine (if running) and the cycle worker; the rest keeps running."""
        machine = self.machine
        if machine is not None and machine.state not in (State.STOPPED, State.ABORTED, State.ABORTING, State.STOPPING):
            try:
                machine.command(Command.STOP, source="controller", reason=reason)
            except SupervisorError:
                pass
        if self.worker is not None:
            try:
                self.worker.stop(30.0)
            except SupervisorError as err:
                log.error("cycle_worker_stuck", error=str(err))
            self.worker = None

    def close(self) -> None:
        """Stop everything in reverse order; safe to call twice."""
        self.stop_cycle()
        self._acting_stop.set()
        if self._acting_thread is not None:
            self._acting_thread.join(5.0)
            self._acting_thread = None
        if self.interlocks is not None:
            self.interlocks.close()
            self.interlocks = None
        if self._opened:
            try:
                self.devices.servo.stop_stream()
                self.devices.io.set_valves((1, 2, 3, 4), False)
            except Exception as err:
                log.warning("cell_outputs_on_close", error=str(err))
        self.devices.close()
        self._opened = False
        if self._remove_recorder is not None:
            self._remove_recorder()
            self._remove_recorder = None
        if self._recorder is not None:
            self._recorder.close()
            self._recorder = None
        if self.ledger is not None:
            self.ledger.close()
            self.ledger = None

    def __enter__(self) -> "CellController":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- operation -------------------------------------------------------------

    def command(self, command: Command | str, *, reason: str = "") -> State:
        return self.machine.command(command, source="operator", reason=reason)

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

    def status(self) -> dict[str, Any]:
        m = self.machine
        return {
            "state": m.state.title if m else None,
            "mode": m.mode.title if m else None,
            "last_error": self.worker.last_error if self.worker else "",
            "items_done": self.worker.items_done if self.worker else 0,
            "boxes": self.boxes_status(),
        }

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
        if self.machine is None or self.ledger is None or self.boxes is None:
            raise SupervisorError("the cell is not started")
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

    def threads_alive(self) -> str:
        """"" while the interlock, acting-state and cycle threads all run; else the dead one."""
        if self.interlocks is not None and not self.interlocks.alive:
            return "interlocks"
        if self._acting_thread is not None and not self._acting_thread.is_alive():
            return "acting states"
        if self.worker is not None and not self.worker.alive:
            return "cycle"
        return ""

    def drive_faults(self) -> dict[str, str]:
        """Drives that report a fault: name -> "fault code 0x…" (for the operator)."""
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

        from cellctl.supervisor.cycle import CycleConfig as SupervisorCycleConfig
        from cellctl.supervisor.vision_adapter import _write_atomically

        saved = self.photo_dir / "background.png"
        eye = SupervisorCycleConfig().arrival_photo_eye
        try:
            occupied = bool(self.devices.conveyor.photo_eyes()[eye])
        except (CellError, KeyError) as err:
            log.warning("background_eye_unreadable", error=str(err))
            occupied = True
        if occupied and saved.is_file():
            image = cv2.imread(str(saved), cv2.IMREAD_COLOR)
            if image is not None:
                log.warning("background_from_file", reason=f"an item lies in the {eye} beam", path=str(saved))
                return image
        frame = self.devices.model_camera.grab()
        if occupied:
            log.warning("background_with_item", reason=f"an item lies in the {eye} beam and no saved background")
            return frame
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
        actions = {
            State.RESETTING: self._on_resetting,
            State.STOPPING: self._on_stopping,
            State.ABORTING: self._on_aborting,
        }
        while not self._acting_stop.is_set():
            m = self.machine
            sequence = m.sequence
            if m.state.is_acting and m.state is not State.EXECUTE:
                run_acting_state(m, actions, source="controller")
                continue
            m.wait_change(sequence, self.acting_period_s)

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
            except CellError as err:
                return f"cannot read the photo-eyes before Start: {err}"
            if blocked:
                return (f"item {blocker} (needs attention) lies in the model station's photo-eye beam: "
                        "take it off the belt and resolve it before Start")
        try:
            vacuum = self.devices.io.read_inputs().vacuum
        except CellError as err:
            return f"cannot read the vacuum switches before Start: {err}"
        held = [str(pad) for pad, on in enumerate(vacuum, start=1) if on]
        if held and self.ledger is not None and self.ledger.items(states=(ItemState.HELD,)):
            return None  # the ledger's held item: Start resumes its place step
        if held:
            return (f"pad(s) {', '.join(held)} still hold an item: release it (valves off, blow-off) "
                    "and put it aside before Start")
        return None

    def _on_resetting(self) -> None:
        d = self.devices
        d.io.set_output("compressor", True)
        if d.conveyor.faults():
            d.conveyor.reset_fault()
        states = d.servo.states()
        if any(s.fault_code or s.power_state.name == "FAULT" for s in states.values()):
            d.servo.fault_reset()
        d.servo.enable(timeout_s=5.0)

    def _on_stopping(self) -> None:
        self.devices.conveyor.stop()

    def _on_aborting(self) -> None:
        d = self.devices
        errors = []
        for action in (d.servo.quick_stop, d.conveyor.stop):
            try:
                action()
            except Exception as err:
                errors.append(str(err))
        if errors:
            log.error("abort_actions_failed", errors=errors)
