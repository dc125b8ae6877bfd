"""The pick cycle: one item from the model station into its own box.

A step sequencer against small protocols of the devices (:class:`Belt`,
:class:`Valves`, :class:`ModelCamera`, :class:`StereoCamera`,
:class:`Vision`, :class:`Arm`) -- the drivers' own classes
(``ConveyorDriver``, ``DigitalIO``, ``Camera``, ``StereoPair``) satisfy the
device protocols as they are; the vision and motion layers get thin adapters.

Every physical step is bracketed by the ledger: the record is committed
BEFORE the step moves anything (``begin_step``), its outcome after it
(``end_step``)::

    arrival (photo-eye)          add_item                  arrived
    model photo + photo model    begin/end "model"         -> modelled
    belt index to the pick st.   begin/end "index"         -> at_pick
    observation pose, stereo,    begin/end "recognize"     -> recognized
      recognise / move over / recognise again until the correction is
      below tolerance (each recognition recorded); not found -> rejected
    safe-range check (no motion) refused                  -> rejected
    approach, descend, valves,   begin/end "pick"          -> held
      vacuum on every pad within the timeout, lift, vacuum still held;
      else valves off, lift, back to recognition; after the last attempt
      -> rejected
    move to the box, valves off, begin/end "place" (box)   -> placed
      blow-off pulse, release confirmed; else -> needs_attention
    back to the observation pose

Before each physical step the cycle checks that the machine is in Execute;
otherwise it stops at that safe point with :class:`CycleInterrupted` and the
item rests in a state the next :meth:`PickCycle.run_item` resumes from.
Stopping (the controlled stop) is the exception for an item in the pads: its
place step still runs (an item is never left hanging in the pads by a Stop),
and once the cycle rests the arm is parked at the observation pose
(:meth:`PickCycle.park`); Abort, Hold and Suspend stop before the place.
When the place cannot be done in Stopping (no free box, the place step not
recorded, the carry to the box refused or stopped before the valves opened),
the item is put back (:meth:`PickCycle._put_back`)::

    belt unmoved since the pick  begin/end "put_back"      -> at_pick
      down to the pick pose, release confirmed, lift       (the next Start
                                                             picks it again)
    else a put-back station      begin "put_back", release -> rejected
    neither, or the put-back fails: needs_attention and the error raised (Abort)

A
driver or motion error inside a step leaves the item's whereabouts unknown:
the item is marked ``needs_attention`` with the step and the error, and the
error is raised for the worker, which aborts the machine.

Threading: :class:`CycleWorker` runs the cycle in its own thread
(``cellctl-cycle``); slow work (image grabs, recognition) happens there and
never in the interlock thread.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from cellctl.errors import KNOWN_ERRORS, CellError, ConfigError, DriverTimeoutError, SafetyRangeError, SupervisorError
from cellctl.ledger import ItemRecord, ItemState, Ledger
from cellctl.logs import get_logger
from cellctl.supervisor.packml import Command, PackMLMachine, State

log = get_logger("supervisor.cycle")


# -- what the cycle needs from the devices -------------------------------------


class Belt(Protocol):
    """:class:`drivers.conveyor.base.ConveyorDriver` satisfies this."""

    def index(self, distance_mm: float, speed_mm_s: float, timeout_s: float) -> float: ...
    def wait_photo_eye(self, name: str, edge: str = "rising", timeout_s: float = 10.0) -> Any: ...
    # Optional: ``position_mm()``, the belt's encoder position, mm (the put-back checks
    # that the belt has not moved since the pick); ``photo_eyes()``, the beams.


class Valves(Protocol):
    """:class:`drivers.io.base.DigitalIO` satisfies this."""

    def set_valves(self, pads: Iterable[int], on: bool) -> None: ...
    def set_output(self, name: str, on: bool) -> None: ...
    def wait_vacuum(self, pads: Iterable[int], timeout_s: float, *, present: bool = True) -> Any: ...
    def read_inputs(self) -> Any: ...


class ModelCamera(Protocol):
    """:class:`drivers.camera.interface.Camera` satisfies this."""

    def grab(self, timeout_s: float | None = None) -> Any: ...


class StereoCamera(Protocol):
    """:class:`drivers.camera.stereo.StereoPair` satisfies this."""

    def grab_pair(self, timeout_s: float | None = None) -> tuple[Any, Any]: ...


@dataclass(frozen=True)
class PickedAt:
    """Where a held item was picked: the pose it was picked at and the belt's position then."""

    pose: Pose
    belt_mm: float | None


@dataclass(frozen=True)
class ModelFiles:
    photo_path: Path
    model_path: Path


@dataclass(frozen=True)
class Pose:
    """A recognition result, in the hand frame Σ_H (vision contract)."""

    x_mm: float
    y_mm: float
    z_mm: float
    theta_deg: float
    fitness: float
    found: bool
    elapsed_ms: float | None = None
    #: The model's scale the recognizer fitted (its thickness estimate), for drawing the found
    #: model as it was matched (cellctl.vision.draw.overlay).
    scale: float = 1.0


class Vision(Protocol):
    def build_model(self, item_id: str, photo: Any) -> ModelFiles:
        """Save the model photo and build its photo model; return both paths.

        A vision may also offer ``belt_offset_mm(item_id)``: the item's centre
        along the belt relative to the model station, mm (``CycleSettings.centre_items``)."""

    def recognize(self, item_id: str, left: Any, right: Any) -> Pose:
        """Recognise the item's photo model in a stereo pair."""


class Arm(Protocol):
    """The motion layer as the cycle sees it (blocking moves)."""

    def move_to_observation(self) -> None: ...
    def move_over(self, pose: Pose) -> None:
        """Move the hand so that the item is at (0, 0, ·, 0) in Σ_H."""
    def check_pick(self, pose: Pose) -> None:
        """Safe-range check of the whole pick motion; SafetyRangeError, nothing moved."""
    def approach_and_descend(self, pose: Pose) -> None:
        """Down to the pick pose planned by the last ``check_pick``; the put-back uses
        it again with the item in the pads (the same spot on the belt)."""
    def lift(self) -> None: ...
    def move_to_box(self, box: str) -> None:
        """Carry to ``box`` (or to the put-back station, by its name)."""


# -- configuration ------------------------------------------------------------


@dataclass(frozen=True)
class CycleSettings:
    """The pick cycle's settings (derived from the ``cycle:`` section of the cell
    configuration by :func:`cellctl.cell.settings.cycle_settings`)."""

    pads: tuple[int, ...] = (1, 2, 3, 4)
    arrival_photo_eye: str = "model_station"
    arrival_timeout_s: float = 60.0
    #: Belt travel from the model station to the pick station.
    model_to_pick_mm: float = 1200.0
    #: Index by model_to_pick_mm minus where the photo put the item's centre
    #: (``Vision.belt_offset_mm``), so its centre, not its leading edge, reaches the pick station.
    centre_items: bool = False
    #: An offset beyond this (a photo that does not show the whole item) is not trusted.
    max_centre_offset_mm: float = 300.0
    index_speed_mm_s: float = 250.0
    index_timeout_s: float = 15.0
    grab_timeout_s: float = 1.0
    max_recognitions: int = 4
    #: The recognise / move over loop ends when the correction is below these.
    correction_tolerance_mm: float = 2.0
    correction_tolerance_deg: float = 1.0
    max_pick_attempts: int = 2
    vacuum_timeout_s: float = 1.0
    release_timeout_s: float = 1.0
    blow_off_output: str = "blow_off"
    blow_off_s: float = 0.15
    #: Where a held item goes at a controlled stop when neither its box nor the spot on
    #: the belt it was picked from can take it (a name ``Arm.move_to_box`` knows); None: none.
    put_back_station: str | None = None
    #: The belt counts as unmoved since the pick within this (its encoder, mm).
    put_back_belt_tolerance_mm: float = 2.0

    def __post_init__(self) -> None:
        positive = ("arrival_timeout_s", "model_to_pick_mm", "index_speed_mm_s", "index_timeout_s",
                    "grab_timeout_s", "correction_tolerance_mm", "correction_tolerance_deg",
                    "vacuum_timeout_s", "release_timeout_s", "blow_off_s", "put_back_belt_tolerance_mm")
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"cycle.{name}: must be a positive number (got {value!r})")
        for name in ("max_recognitions", "max_pick_attempts"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ConfigError(f"cycle.{name}: must be an integer >= 1 (got {getattr(self, name)!r})")
        if not self.pads or any(p not in (1, 2, 3, 4) for p in self.pads):
            raise ConfigError(f"cycle.pads: pads are numbered 1-4 (got {self.pads!r})")


#: Steps that still run once a Stop came (Stopping): the item in the pads goes to its box,
#: or back where it came from.
FINISHED_IN_STOPPING = ("place", "put_back")
#: Attention steps of an item that is still at (or just past) the model station.
ARRIVAL_STEPS = ("arrived", "modelled", "model", "index")


class CycleInterrupted(SupervisorError):
    """The machine left Execute; the cycle stopped at a safe point."""


def own_box_per_item(item_id: str) -> str:
    """Default box naming: every item gets its own mailing box."""
    return f"box-{item_id}"


class PickCycle:
    """Runs items through the cell, committing ledger records before each step."""

    def __init__(self, *, ledger: Ledger, machine: PackMLMachine, belt: Belt, io: Valves,
                 model_camera: ModelCamera, stereo: StereoCamera, vision: Vision, arm: Arm,
                 config: CycleSettings | None = None,
                 box_for: Callable[[str], str] = own_box_per_item,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.ledger = ledger
        self.machine = machine
        self.belt = belt
        self.io = io
        self.model_camera = model_camera
        self.stereo = stereo
        self.vision = vision
        self.arm = arm
        self.config = config or CycleSettings()
        self.box_for = box_for
        self._sleep = sleep
        #: item id -> where the item now in the pads was picked (for a put-back).
        self._picked: dict[str, PickedAt] = {}

    # -- entry points ----------------------------------------------------------

    def wait_arrival(self, item_id: str | None = None) -> ItemRecord | None:
        """Wait for the next item at the model station and record it; None
        when no item came within ``arrival_timeout_s`` (an empty belt is normal)."""
        self._checkpoint("arrival")
        eye = self.config.arrival_photo_eye
        if self._beam_blocked(eye):
            # Its edge came while nobody watched (a restart or a failed stop
            # during the arrival run): recorded now, unless it is a known item.
            blocker = self.item_in_arrival_beam()
            if blocker is not None:
                raise SupervisorError(f"item {blocker} (needs attention) lies in the {eye} photo-eye's beam: "
                                      "take it off the belt and resolve it before Start")
            record = self.ledger.add_item(item_id)
            log.warning("item_arrived_unseen", item=record.item_id, eye=eye)
            return record
        try:
            self.belt.wait_photo_eye(eye, "rising", self.config.arrival_timeout_s)
        except DriverTimeoutError:
            return None
        record = self.ledger.add_item(item_id)
        log.info("item_arrived", item=record.item_id)
        return record

    def _beam_blocked(self, eye: str) -> bool:
        read = getattr(self.belt, "photo_eyes", None)
        return bool(read()[eye]) if read is not None else False

    def item_in_arrival_beam(self) -> str | None:
        """The newest item, when it is flagged while still at the model station
        (the item a blocked arrival beam most likely shows); else None."""
        newest = self.ledger.items(limit=1)
        if not newest:
            return None
        record = newest[-1]
        if record.state is ItemState.NEEDS_ATTENTION and record.attention_step in ARRIVAL_STEPS:
            return record.item_id
        return None

    def resumable(self) -> list[ItemRecord]:
        """Items the cycle can continue (no open step, not final, not flagged)."""
        states = (ItemState.ARRIVED, ItemState.MODELLED, ItemState.AT_PICK, ItemState.RECOGNIZED, ItemState.HELD)
        return [r for r in self.ledger.items(states=states) if r.current_step is None]

    def run_item(self, item_id: str) -> ItemRecord:
        """Take the item from its ledger state to placed, rejected or needs_attention."""
        while True:
            record = self.ledger.item(item_id)
            state = record.state
            if state.is_final or state is ItemState.NEEDS_ATTENTION:
                return record
            if state is ItemState.ARRIVED:
                self._model(item_id)
            elif state is ItemState.MODELLED:
                self._index(item_id)
            elif state in (ItemState.AT_PICK, ItemState.RECOGNIZED):
                pose = self._recognize(item_id)
                if pose is not None:
                    # A box first: with every box of the set given, the cell stops
                    # while the item still lies on the belt, not with it in the pads.
                    check_free = getattr(self.box_for, "check_free", None)
                    if check_free is not None:
                        check_free(item_id)
                    self._pick(item_id, pose)
            elif state is ItemState.HELD:
                self._place(item_id)
            else:  # picking / placing with no open step cannot happen
                self.ledger.mark_attention(item_id, f"unexpected state {state.value} with no step open")

    # -- the steps -------------------------------------------------------------

    def _model(self, item_id: str) -> None:
        self._checkpoint("model")
        self.ledger.begin_step(item_id, "model")
        with self._step(item_id, "model"):
            photo = self.model_camera.grab(self.config.grab_timeout_s)
            files = self.vision.build_model(item_id, photo)
            self.ledger.record_model(item_id, photo_path=files.photo_path, model_path=files.model_path)
        self.ledger.end_step(item_id, "model", ok=True)

    def _index(self, item_id: str) -> None:
        self._checkpoint("index")
        self.ledger.begin_step(item_id, "index")
        c = self.config
        with self._step(item_id, "index"):
            offset = self._centre_offset_mm(item_id)
            moved = self.belt.index(c.model_to_pick_mm - offset, c.index_speed_mm_s, c.index_timeout_s)
        detail = f"moved {moved:.1f} mm" + (f" (centre {offset:+.1f} mm from the model station)" if offset else "")
        self.ledger.end_step(item_id, "index", ok=True, detail=detail)

    def _centre_offset_mm(self, item_id: str) -> float:
        measure = getattr(self.vision, "belt_offset_mm", None) if self.config.centre_items else None
        if measure is None:
            return 0.0
        offset = float(measure(item_id))
        if not (math.isfinite(offset) and abs(offset) <= self.config.max_centre_offset_mm):
            log.warning("centre_offset_ignored", item=item_id, offset_mm=offset,
                        limit_mm=self.config.max_centre_offset_mm)
            return 0.0
        return offset

    def _recognize(self, item_id: str) -> Pose | None:
        c = self.config
        self._checkpoint("recognize")
        self.ledger.begin_step(item_id, "recognize")
        with self._step(item_id, "recognize"):
            self.arm.move_to_observation()
            pose = None
            for iteration in range(1, c.max_recognitions + 1):
                left, right = self.stereo.grab_pair(c.grab_timeout_s)
                pose = self.vision.recognize(item_id, left, right)
                self.ledger.record_recognition(
                    item_id, x_mm=pose.x_mm, y_mm=pose.y_mm, z_mm=pose.z_mm, theta_deg=pose.theta_deg,
                    fitness=pose.fitness, found=pose.found, elapsed_ms=pose.elapsed_ms)
                if not pose.found:
                    break
                correction_mm = math.hypot(pose.x_mm, pose.y_mm)
                if correction_mm < c.correction_tolerance_mm and abs(pose.theta_deg) < c.correction_tolerance_deg:
                    break
                if iteration == c.max_recognitions:
                    pose = None
                    break
                self._checkpoint("recognize")
                self.arm.move_over(pose)
        if pose is None:
            self.ledger.end_step(item_id, "recognize", ok=False,
                                 detail=f"correction above tolerance after {c.max_recognitions} recognitions")
            self.ledger.reject(item_id, "recognition did not converge")
            return None
        if not pose.found:
            self.ledger.end_step(item_id, "recognize", ok=False, detail=f"not found (fitness {pose.fitness:.3f})")
            failed_pick = next((s for s in reversed(self.ledger.steps(item_id))
                                if s.step == "pick" and s.outcome == "failed"), None)
            if failed_pick is not None:
                # The pads touched it: not on the belt any more means not riding into the
                # reject bin either (it may hang in the pads or lie fallen): the operator looks.
                self.ledger.mark_attention(item_id, f"not found at the pick station after a failed pick "
                                           f"({failed_pick.detail})", step="pick")
                return None
            self.ledger.reject(item_id, "item not found at the pick station")
            return None
        self.ledger.end_step(item_id, "recognize", ok=True)
        return pose

    def _pick(self, item_id: str, pose: Pose) -> None:
        c = self.config
        try:
            self.arm.check_pick(pose)  # before anything moves
        except SafetyRangeError as err:
            self.ledger.reject(item_id, f"pick outside the safe range: {err}")
            return
        self._checkpoint("pick")
        step = self.ledger.begin_step(item_id, "pick")
        with self._step(item_id, "pick"):
            self.arm.approach_and_descend(pose)
            self.io.set_valves(c.pads, True)
            failure = ""
            try:
                self.io.wait_vacuum(c.pads, c.vacuum_timeout_s)
            except DriverTimeoutError as err:
                failure = f"vacuum not confirmed: {err}"
            if failure:
                self.io.set_valves(c.pads, False)
                self.arm.lift()
            else:
                self.arm.lift()
                vacuum = self.io.read_inputs().vacuum
                lost = [p for p in c.pads if not vacuum[p - 1]]
                if lost:
                    failure = f"vacuum lost during the lift on pad(s) {', '.join(map(str, lost))}"
                    self.io.set_valves(c.pads, False)
        if not failure:
            self.ledger.end_step(item_id, "pick", ok=True)
            self._picked = {item_id: PickedAt(pose, self._belt_position_mm())}
            return
        self.ledger.end_step(item_id, "pick", ok=False, detail=failure)
        log.warning("pick_failed", item=item_id, attempt=step.attempt, reason=failure)
        if step.attempt >= c.max_pick_attempts:
            self.ledger.reject(item_id, f"{failure} (after {step.attempt} attempts)")
        # Otherwise the item is at_pick again: run_item recognises it once more.

    def _place(self, item_id: str) -> None:
        self._checkpoint("place")
        # A held item may have been resumed after a stop or hold: it must still
        # hang in the pads before the arm carries "it" to a box.
        if not self._pads_hold():
            self.ledger.mark_attention(item_id, "no suction pad holds the item any more before the place",
                                       step="place")
            return
        try:
            box = self.box_for(item_id)
            self.ledger.begin_step(item_id, "place", box=box)
        except KNOWN_ERRORS as err:
            if self.machine.state is not State.STOPPING:
                raise
            self._put_back(item_id, f"no place in a box: {err}")
            return
        refused = ""
        with self._step(item_id, "place"):
            try:
                self.arm.move_to_box(box)
            except KNOWN_ERRORS as err:
                if self.machine.state is not State.STOPPING:
                    raise
                # The valves are still open: the item is in the pads, in no box.
                refused = f"carry to {box} not done: {err}"
                self.ledger.abandon_step(item_id, "place", refused)
            released = "" if refused else self._release(f"over {box}")
        if refused:
            self._put_back(item_id, refused)
            return
        self.ledger.end_step(item_id, "place", ok=not released, detail=released)
        self._picked.pop(item_id, None)
        self.arm.move_to_observation()

    def _release(self, where: str) -> str:
        """Valves off, blow-off pulse, release confirmed; "" or what went wrong."""
        c = self.config
        # "No vacuum" after the release cannot tell a released item from one
        # that fell on the way (a leak): look before opening the valves.
        fell = not self._pads_hold()
        self.io.set_valves(c.pads, False)
        self.io.set_output(c.blow_off_output, True)
        try:
            self._sleep(c.blow_off_s)
        finally:
            self.io.set_output(c.blow_off_output, False)
        try:
            self.io.wait_vacuum(c.pads, c.release_timeout_s, present=False)
            released = ""
        except DriverTimeoutError as err:
            released = f"release not confirmed: {err}"
        if fell:
            released = f"no pad held the item {where}: it fell during the transfer"
        return released

    def _put_back(self, item_id: str, why: str) -> None:
        """Stopping, the item in the pads and no box for it (``why``): back on the belt
        where it was picked (at_pick), else into the put-back station (rejected), then
        the arm at the observation pose.  With neither, or when the put-back fails, the
        item is marked needs_attention and the error raised (the worker aborts)."""
        c = self.config
        picked = self._picked.get(item_id)
        gone = self._belt_spot_gone(picked)
        if gone and not c.put_back_station:
            reason = f"{why}; not put back: {gone} and no put-back station is configured"
            self.ledger.mark_attention(item_id, reason, step="place")
            raise SupervisorError(f"item {item_id}: {reason}")
        if gone:
            where, over = (f"into the put-back station {c.put_back_station}",
                           f"over the put-back station {c.put_back_station}")
        else:
            where = over = "on the belt at the pick station"
        self._checkpoint("put_back")
        log.warning("put_back", item=item_id, where=where, reason=why)
        with self._step(item_id, "put_back"):
            self.ledger.begin_step(item_id, "put_back", detail=f"{where}: {why}")
            if gone:
                self.arm.move_to_box(c.put_back_station)
            else:
                self.arm.approach_and_descend(picked.pose)
            released = self._release(over)
            if not gone:
                self.arm.lift()
        if released:
            self.ledger.end_step(item_id, "put_back", ok=False, detail=f"put back {where}: {released}")
            raise SupervisorError(f"item {item_id}: {why}; put back {where}: {released}")
        self._picked.pop(item_id, None)
        if gone:
            self.ledger.reject(item_id, f"put back {where} at the controlled stop: {why}")
        else:
            self.ledger.end_step(item_id, "put_back", ok=True, detail=f"put back {where}: {why}")
        self.arm.move_to_observation()

    def _belt_spot_gone(self, picked: PickedAt | None) -> str:
        """"" while the spot the item was picked from is still under the arm; else why not."""
        if picked is None:
            return "where it was picked is not known"
        if picked.belt_mm is None:
            # No encoder to read: the cycle itself moves the belt only to bring or index an
            # item, never while one is held.
            return ""
        now = self._belt_position_mm()
        if not (math.isfinite(picked.belt_mm) and now is not None and math.isfinite(now)):
            return "the belt's position could not be read"
        moved = abs(now - picked.belt_mm)
        if moved > self.config.put_back_belt_tolerance_mm:
            return f"the belt moved {moved:.1f} mm since the pick"
        return ""

    def _belt_position_mm(self) -> float | None:
        """The belt's encoder position; None for a belt without one, NaN when it cannot be read."""
        read = getattr(self.belt, "position_mm", None)
        if read is None:
            return None
        try:
            return float(read())
        except KNOWN_ERRORS as err:
            log.warning("belt_position_unread", error=str(err))
            return math.nan

    def _pads_hold(self) -> bool:
        vacuum = self.io.read_inputs().vacuum
        return any(vacuum[p - 1] for p in self.config.pads)

    # -- helpers -----------------------------------------------------------------

    def _checkpoint(self, step: str) -> None:
        state = self.machine.state
        if state is State.STOPPING and step in FINISHED_IN_STOPPING:
            return  # the controlled stop finishes the item in the pads
        if state is not State.EXECUTE:
            raise CycleInterrupted(f"cycle paused before {step}: machine in {state.title}")

    def park(self) -> None:
        """The controlled stop's end: the arm back at the observation pose (clear of
        the belt and the rack) unless a pad still holds something."""
        if self._pads_hold():
            log.warning("park_skipped", reason="a suction pad still holds an item")
            return
        self.arm.move_to_observation()

    def _step(self, item_id: str, step: str) -> "_StepGuard":
        return _StepGuard(self.ledger, item_id, step)


class _StepGuard:
    """Marks the item needs_attention when a physical step raises.

    A :class:`CycleInterrupted` inside a step (a safe point between two
    moves) is no mystery: the step ends as failed and the item stays where
    its state says, for the cycle to resume.
    """

    def __init__(self, ledger: Ledger, item_id: str, step: str) -> None:
        self.ledger, self.item_id, self.step = ledger, item_id, step

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind: type[BaseException] | None, error: BaseException | None, _tb: Any) -> None:
        if isinstance(error, CycleInterrupted):
            self.ledger.end_step(self.item_id, self.step, ok=False, detail=str(error))
            return
        if error is not None:
            reason = f"{self.step} failed: {error}" if isinstance(error, KNOWN_ERRORS) else \
                f"{self.step} failed: {type(error).__name__}: {error}"
            try:
                self.ledger.mark_attention(self.item_id, reason, step=self.step)
            except CellError as err:  # the ledger itself failed: log, keep the first error
                log.error("ledger_mark_attention_failed", item=self.item_id, error=str(err))


class CycleWorker:
    """Runs :class:`PickCycle` in its own thread while the machine is in Execute.

    An item left over from a hold or a suspension is resumed first; then the
    worker waits for arrivals.  A step error (device fault, motion refusal)
    aborts the machine with the error as the reason.
    """

    def __init__(self, cycle: PickCycle, *, name: str = "cellctl-cycle", poll_s: float = 0.05) -> None:
        self.cycle = cycle
        self.machine = cycle.machine
        self._name = name
        self._poll_s = poll_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.last_error: str = ""
        self.items_done = 0
        # Set while the worker is outside an item (at a safe point).
        self._at_rest = threading.Event()
        self._at_rest.set()

    def start(self) -> "CycleWorker":
        if self._thread is not None:
            raise SupervisorError("cycle worker already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout_s)
            if thread.is_alive():
                raise SupervisorError(f"cycle worker did not stop within {timeout_s} s")

    @property
    def alive(self) -> bool:
        """True while the worker's thread runs (the daemon's watchdog gate)."""
        return self._thread is not None and self._thread.is_alive()

    def wait_at_rest(self, timeout_s: float) -> bool:
        """Wait until the worker is outside an item (its step ended at a safe point); False on timeout."""
        return self._at_rest.wait(timeout_s)

    def __enter__(self) -> "CycleWorker":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self.machine.state is not State.EXECUTE:
                self.machine.wait_change(self.machine.sequence, self._poll_s)
                continue
            self._at_rest.clear()
            try:
                self.run_once()
            except CycleInterrupted as err:
                log.info("cycle_interrupted", reason=str(err))
                self._park_if_stopping()
            except KNOWN_ERRORS as err:
                self._fail(str(err))
            except Exception as err:  # a bug: still never leave the cell running blind
                self._fail(f"{type(err).__name__}: {err}")
            finally:
                self._at_rest.set()

    def _park_if_stopping(self) -> None:
        """Stopping: the arm parked before the worker reports itself at rest; a failed
        park is the cycle's failure (Abort), never a Stopped with the arm anywhere."""
        if self.machine.state is not State.STOPPING:
            return
        try:
            self.cycle.park()
        except KNOWN_ERRORS as err:
            self._fail(f"park at the controlled stop failed: {err}")

    def run_once(self) -> ItemRecord | None:
        """Resume a left-over item or take the next arrival, to its end."""
        pending = self.cycle.resumable()
        if pending:
            item_id = pending[0].item_id
        else:
            arrived = self.cycle.wait_arrival()
            if arrived is None:
                return None
            item_id = arrived.item_id
        record = self.cycle.run_item(item_id)
        self.items_done += 1
        log.info("item_done", item=item_id, state=record.state.value)
        return record

    def _fail(self, reason: str) -> None:
        self.last_error = reason
        log.error("cycle_failed", reason=reason)
        try:
            self.machine.command(Command.ABORT, source="cycle", reason=reason)
        except SupervisorError:
            pass  # already aborting
