"""What the control API drives: the :class:`Controller` protocol, and
:class:`PackMLController`, its adapter onto the supervisor's PackML machine
(:mod:`cellctl.supervisor.packml`).

Commands get serial numbers, like LinuxCNC's command channel: ``command()``
returns at once with the serial once the machine accepted the command (it
raises :class:`~cellctl.errors.SupervisorError` when the machine refuses it);
``wait(serial, timeout_s)`` reports completion: ``done`` when the machine
reaches the wait state the command leads to (Start → Execute, Stop → Stopped,
Reset → Idle, …), ``failed`` when another command (an Abort, a Stop, an
interlock) takes the machine elsewhere first, ``timeout`` otherwise.

What is integrated: the PackML machine, unit modes, the manual-motion rule
(jog/home/force only outside Production and at rest), E-stop → Abort, the
acting states completed by :meth:`PackMLController.tick` from the supervisor
loop.  Without devices (``--dry-run``) the acting states have no action,
homing and jogging move a joint table, and forcing changes an output table.
With devices (:class:`CellDevices`, :mod:`cellctl.daemon.devices`): Aborting
quick-stops the drives and stops the conveyor (valves untouched), Stopping
stops the conveyor and puts the outputs in their safe state, E-stop
quick-stops at once, ``io``/``force_output`` go to the coupler.  With the whole
cell (``cell=``, a :class:`~cellctl.cell.controller.CellController` that
the daemon starts): the cell owns the acting states, the interlocks and the
pick cycle in Execute; homing and jogging go to ``motion=``
(:class:`ManualMotion`, :mod:`cellctl.daemon.motion`), and their commands
complete when the motion ends.

``status()["attention"]`` lists what an operator must do, one
``{"what", "do"}`` per finding (:func:`operator_attention`).
"""

from __future__ import annotations

import itertools
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, runtime_checkable

from cellctl.daemon.attention import operator_attention
from cellctl.errors import CellError, SupervisorError
from cellctl.logs import get_logger
from cellctl.supervisor.packml import (
    STATE_COMPLETE,
    Command,
    PackMLMachine,
    State,
    Transition,
    UnitMode,
    run_acting_state,
)

log = get_logger("daemon.controller")

# PA-10-7C joint names (see the kinematics configuration).
JOINTS = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")
# Output names of the I/O coupler (coils 0-9 of the digital I/O map,
# drivers.io.config.DEFAULT_OUTPUTS; a cell config may rename them).
OUTPUTS = ("valve_1", "valve_2", "valve_3", "valve_4", "compressor", "blow_off",
           "light_green", "light_amber", "light_red", "buzzer")

# Serials of completed commands kept for late wait() calls.
MAX_TRACKED = 1000


@runtime_checkable
class Controller(Protocol):
    """What the control API needs from the cell."""

    def status(self) -> dict[str, Any]: ...
    def command(self, name: str, **args: Any) -> int: ...
    def resolve_item(self, item_id: str, outcome: str, note: str) -> int: ...
    def exchange_boxes(self, note: str) -> int: ...
    def wait(self, serial: int, timeout_s: float) -> dict[str, Any]: ...
    def items(self, limit: int = 100) -> list[dict[str, Any]]: ...
    def logs(self, lines: int = 50) -> list[dict[str, Any]]: ...
    def io(self) -> dict[str, Any]: ...
    def estop(self) -> int: ...
    def force_output(self, name: str, on: bool) -> int: ...
    def home(self, joint: str | None = None) -> int: ...
    def jog(self, **args: Any) -> int: ...


class ManualMotion(Protocol):
    """Homing and jogging through the motion layer (:mod:`cellctl.daemon.motion`).

    ``done(ok, reason)`` is called once when a started motion ends."""

    def home(self, joints: list[str] | None, done: Callable[[bool, str], None]) -> None: ...
    def step_joint(self, joint: str, step_deg: float, done: Callable[[bool, str], None]) -> None: ...
    def jog_joint(self, joint: str, speed_deg_s: float) -> None: ...
    def step_cartesian(self, axis: str, step: float, frame: str, done: Callable[[bool, str], None]) -> None: ...
    def jog_stop(self) -> None: ...
    def abort(self) -> None: ...
    def status(self) -> dict[str, Any]: ...
    def close(self) -> None: ...


class CellDevices(Protocol):
    """The device side the lead's integration provides (not in dry-run)."""

    names: list[str]

    def quick_stop(self) -> None: ...
    def stop_conveyor(self) -> None: ...
    def outputs_safe(self) -> None: ...
    def set_output(self, name: str, on: bool) -> None: ...
    def read_io(self) -> dict[str, Any]: ...
    def close(self) -> None: ...


@dataclass
class _Tracked:
    serial: int
    name: str
    target: State | None
    after_sequence: int
    outcome: str = "pending"
    reason: str = ""
    done: threading.Event = field(default_factory=threading.Event)

    def finish(self, outcome: str, reason: str = "") -> None:
        if self.outcome == "pending":
            self.outcome, self.reason = outcome, reason
            self.done.set()


class PackMLController:
    """:class:`Controller` on a :class:`PackMLMachine`."""

    def __init__(
        self,
        machine: PackMLMachine | None = None,
        *,
        devices: CellDevices | None = None,
        ledger: Any = None,
        log_buffer: Any = None,
        joints: tuple[str, ...] = JOINTS,
        outputs: tuple[str, ...] = OUTPUTS,
        complete_acting_states: bool = True,
        cell: Any = None,
        motion: ManualMotion | None = None,
    ) -> None:
        self.machine = machine or PackMLMachine()
        self.devices = devices
        self.ledger = ledger
        self.log_buffer = log_buffer
        # False when another owner of the machine (e.g. the cell controller's
        # acting-state loop) runs the acting states' actions and completes them.
        self.complete_acting_states = complete_acting_states
        self.cell = cell
        self.motion = motion
        #: The last transition that stopped, held or suspended the machine (for the attention list).
        self.last_stop: Transition | None = None
        self._serials = itertools.count(1)
        # Re-entrant: the machine calls _on_transition from inside command().
        self._lock = threading.RLock()
        self._tracked: OrderedDict[int, _Tracked] = OrderedDict()
        self._joints_deg = {name: 0.0 for name in joints}
        self._homed = {name: False for name in joints}
        self._outputs = {name: False for name in outputs}
        self._jog_speed_deg_s: dict[str, float] = {}
        self._remove_listener = self.machine.add_listener(self._on_transition)
        # Acting-state actions; none without devices (dry-run).
        self.actions: dict[State, Any] = {}
        if devices is not None:
            self.actions = {State.STOPPING: self._stop_devices, State.ABORTING: self._abort_devices}

    # -- reading -----------------------------------------------------------

    def status(self) -> dict[str, Any]:
        snapshot = self.machine.snapshot()
        snapshot["dry_run"] = self.devices is None
        snapshot["devices"] = list(self.devices.names) if self.devices is not None else []
        snapshot["homed"] = dict(self._homed)
        snapshot["joints_deg"] = dict(self._joints_deg)
        if self.motion is not None:
            snapshot.update(self.motion.status())
        if self.cell is not None:
            snapshot["cycle"] = self.cell.status()
        snapshot["attention"] = operator_attention(self)
        return snapshot

    def items(self, limit: int = 100) -> list[dict[str, Any]]:
        if self.ledger is None:
            return []
        # cellctl.ledger.Ledger: the last ``limit`` items, oldest first.
        return self.ledger.items_as_dicts(limit=limit)

    def logs(self, lines: int = 50) -> list[dict[str, Any]]:
        return self.log_buffer.tail(lines) if self.log_buffer is not None else []

    def io(self) -> dict[str, Any]:
        if self.devices is not None:
            return {**self.devices.read_io(), "dry_run": False}
        return {"outputs": dict(self._outputs), "dry_run": True}

    # -- commands ----------------------------------------------------------

    def command(self, name: str, **args: Any) -> int:
        """A PackML command (``start``, ``stop``, …) or ``mode`` (``mode=``)."""
        if name == "mode":
            return self._mode(args["mode"])
        cmd = Command.parse(name)
        if cmd not in (Command.STOP, Command.ABORT):
            self._refuse_during_manual_motion(cmd.title)
        serial = next(self._serials)
        with self._lock:
            sequence = self.machine.sequence
            acting = self.machine.command(cmd, source=args.get("source", "api"))
            target = STATE_COMPLETE.get(acting, acting)
            # Execute's SC leads to Completing; a command that lands in Execute waits there.
            if acting is State.EXECUTE:
                target = State.EXECUTE
            self._track(_Tracked(serial, cmd.title, target, sequence))
        self._check(serial)
        return serial

    def estop(self) -> int:
        """Stopping is always allowed: Abort unless already aborting/aborted."""
        serial = next(self._serials)
        try:
            if self.devices is not None:
                self.devices.quick_stop()  # first: the drives must not wait for the machine
        finally:
            if self.motion is not None:
                try:
                    self.motion.abort()  # no further homing group, no jog restart
                except Exception as err:
                    log.error("manual motion abort failed", error=str(err))
            # Abort even when the quick stop failed (its error still goes back to the caller).
            with self._lock:
                state = self.machine.state
                tracked = _Tracked(serial, "E-stop", State.ABORTED, self.machine.sequence)
                self._track(tracked)
                if state not in (State.ABORTING, State.ABORTED):
                    self.machine.command(Command.ABORT, source="estop", reason="E-stop from the control API")
            self._check(serial)
            log.warning("estop", serial=serial, state_before=state.title)
        return serial

    def home(self, joint: str | None = None) -> int:
        self.machine.require_manual_motion("homing")
        if self.motion is not None:
            joints = [self._joint(joint)] if joint else None
            return self._motion(f"home {joint or 'all'}", lambda done: self.motion.home(joints, done))
        self._not_with_devices("homing")
        names = [self._joint(joint)] if joint else list(self._homed)
        # Dry-run: homing is instantaneous; with devices the motion layer homes in sequence.
        for name in names:
            self._joints_deg[name] = 0.0
            self._homed[name] = True
        return self._immediate(f"home {joint or 'all'}")

    def jog(self, **args: Any) -> int:
        if args.get("stop"):  # ending a jog is always allowed
            if self.motion is not None:
                self.motion.jog_stop()
            self._jog_speed_deg_s.clear()
            return self._immediate("jog stop")
        self.machine.require_manual_motion("jogging")
        if self.motion is not None:
            return self._motion_jog(args)
        self._not_with_devices("jogging")
        if "joint" in args:
            name = self._joint(args["joint"])
            if args.get("step_deg") is not None:
                self._joints_deg[name] += float(args["step_deg"])
            else:
                self._jog_speed_deg_s[name] = float(args["speed_deg_s"])
            return self._immediate(f"jog {name}")
        return self._immediate(f"jog {args.get('axis')} in {args.get('frame')}")

    def force_output(self, name: str, on: bool) -> int:
        self.machine.require_manual_motion("forcing outputs")
        if name not in self._outputs:
            raise SupervisorError(f"unknown output {name!r}; outputs are {', '.join(self._outputs)}")
        if self.devices is not None:
            self.devices.set_output(name, bool(on))
        self._outputs[name] = bool(on)
        return self._immediate(f"force {name}={int(on)}")

    def resolve_item(self, item_id: str, outcome: str, note: str) -> int:
        """The operator's decision for an item that needs attention (ledger ``resolve``)."""
        ledger = self.cell.ledger if self.cell is not None else self.ledger
        if ledger is None:
            raise SupervisorError("this daemon runs without the item ledger")
        if outcome not in ("placed", "rejected"):
            raise SupervisorError(f"outcome {outcome!r} is not one of placed, rejected")
        try:
            ledger.resolve(item_id, outcome, note)
        except CellError as err:  # unknown item, or not one that needs attention
            raise SupervisorError(str(err)) from err
        return self._immediate(f"resolve {item_id} as {outcome}")

    def exchange_boxes(self, note: str) -> int:
        """The operator shipped the full boxes and put empty ones in the rack (a new box set)."""
        if self.cell is None:
            raise SupervisorError("this daemon runs without the cell (no boxes to exchange)")
        number = self.cell.exchange_boxes(note)
        return self._immediate(f"boxes exchanged: box set {number}")

    def wait(self, serial: int, timeout_s: float) -> dict[str, Any]:
        with self._lock:
            tracked = self._tracked.get(serial)
        if tracked is None:
            raise SupervisorError(f"unknown serial {serial}")
        tracked.done.wait(timeout_s)
        outcome = tracked.outcome if tracked.outcome != "pending" else "timeout"
        result = {"serial": serial, "command": tracked.name, "outcome": outcome,
                  "state": self.machine.state.title}
        if tracked.target is not None:
            result["target"] = tracked.target.title
        if tracked.reason or outcome == "timeout":
            result["reason"] = tracked.reason or f"not in {tracked.target.title if tracked.target else '?'} after {timeout_s} s"
        return result

    # -- the supervisor loop -------------------------------------------------

    def tick(self) -> None:
        """One period of the supervisor loop: complete the current acting state."""
        if self.complete_acting_states:
            run_acting_state(self.machine, self.actions, source="supervisor")

    def controlled_stop(self, timeout_s: float = 10.0) -> str:
        """SIGTERM path: Stop (motion stopped under control, conveyor stopped,
        outputs safe), then wait for Stopped/Aborted while ticking."""
        state = self.machine.state
        if state not in (State.STOPPED, State.ABORTED, State.STOPPING, State.ABORTING, State.CLEARING):
            try:
                self.machine.command(Command.STOP, source="shutdown", reason="service stopping")
            except Exception as err:  # refused: abort instead, never stay running
                log.error("stop refused at shutdown; aborting", error=str(err))
                self.machine.command(Command.ABORT, source="shutdown", reason="service stopping")
        deadline = time.monotonic() + timeout_s
        while self.machine.state not in (State.STOPPED, State.ABORTED) and time.monotonic() < deadline:
            self.tick()
            time.sleep(0.01)
        if self.devices is not None:
            self._stop_devices()
        for name in self._outputs:
            self._outputs[name] = False
        return self.machine.state.title

    def close(self) -> None:
        self._remove_listener()
        if self.motion is not None:
            self.motion.close()
        if self.devices is not None:
            self.devices.close()

    # -- internals -----------------------------------------------------------

    def _refuse_during_manual_motion(self, what: str) -> None:
        """The cycle and a manual motion would both stream to the drives."""
        if self.motion is None:
            return
        activity = self.motion.status().get("motion", "idle")
        if activity != "idle":
            raise SupervisorError(f"{what} refused while manual motion runs ({activity}); "
                                  "wait for it, `cellctl jog stop`, or `cellctl estop`")

    def _mode(self, mode: str) -> int:
        self._refuse_during_manual_motion(f"mode {mode}")
        self.machine.set_mode(UnitMode.parse(mode), source="api")
        return self._immediate(f"mode {mode}")

    def _motion(self, name: str, start: Callable[[Callable[[bool, str], None]], None]) -> int:
        """A motion command whose serial completes when the motion ends."""
        serial = next(self._serials)
        tracked = _Tracked(serial, name, None, self.machine.sequence)
        with self._lock:
            self._track(tracked)

        def done(ok: bool, reason: str = "") -> None:
            tracked.finish("done" if ok else "failed", reason)

        try:
            start(done)
        except BaseException as err:
            tracked.finish("failed", str(err))
            raise
        return serial

    def _motion_jog(self, args: dict[str, Any]) -> int:
        motion = self.motion
        if "joint" in args:
            name = self._joint(args["joint"])
            if args.get("step_deg") is not None:
                step = float(args["step_deg"])
                return self._motion(f"jog {name} {step:+g} deg", lambda done: motion.step_joint(name, step, done))
            motion.jog_joint(name, float(args["speed_deg_s"]))  # continuous: each request is a keep-alive
            return self._immediate(f"jog {name} at {float(args['speed_deg_s']):+g} deg/s")
        axis, step, frame = args.get("axis"), float(args.get("step")), args.get("frame", "world")
        return self._motion(f"jog {axis} {step:+g} in {frame}",
                            lambda done: motion.step_cartesian(axis, step, frame, done))

    def _not_with_devices(self, what: str) -> None:
        if self.devices is not None:
            raise SupervisorError(f"{what} through the motion layer is not integrated in this build")

    def _immediate(self, name: str) -> int:
        serial = next(self._serials)
        tracked = _Tracked(serial, name, None, self.machine.sequence)
        tracked.finish("done")
        with self._lock:
            self._track(tracked)
        return serial

    def _joint(self, name: str) -> str:
        if name not in self._homed:
            raise SupervisorError(f"unknown joint {name!r}; joints are {', '.join(self._homed)}")
        return name

    def _track(self, tracked: _Tracked) -> None:
        self._tracked[tracked.serial] = tracked
        while len(self._tracked) > MAX_TRACKED:
            self._tracked.popitem(last=False)

    def _check(self, serial: int) -> None:
        # The machine may already be in the target (E-stop while Aborted).
        with self._lock:
            tracked = self._tracked.get(serial)
        if tracked is not None and tracked.target is self.machine.state:
            tracked.finish("done")

    def _on_transition(self, transition: Transition) -> None:
        if transition.to_state in (State.ABORTING, State.STOPPING, State.HOLDING, State.SUSPENDING):
            self.last_stop = transition
            if transition.to_state in (State.ABORTING, State.STOPPING) and self.motion is not None:
                try:
                    self.motion.abort()
                except Exception as err:
                    log.error("manual motion abort failed", error=str(err))
        with self._lock:
            pending = [t for t in self._tracked.values() if t.outcome == "pending"]
        for tracked in pending:
            if transition.sequence <= tracked.after_sequence:
                continue
            if transition.to_state is tracked.target:
                tracked.finish("done")
            elif transition.command is not None and transition.sequence > tracked.after_sequence + 1:
                why = transition.reason or f"{transition.command.title} from {transition.source}"
                tracked.finish("failed", f"superseded: {why}; machine went to {transition.to_state.title}")

    def _stop_devices(self) -> None:
        assert self.devices is not None
        self.devices.stop_conveyor()
        self.devices.outputs_safe()

    def _abort_devices(self) -> None:
        assert self.devices is not None
        # Aborting: quick stop and conveyor stop; valves of a held item stay
        # open (the interlock rule), so outputs are not forced here.
        self.devices.quick_stop()
        self.devices.stop_conveyor()

