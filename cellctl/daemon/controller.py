"""What the control API drives: the :class:`Controller` protocol, and
:class:`ApiController`, the daemon's thin adapter from that protocol onto the
one owner of the running cell (:class:`~cellctl.cell.controller.CellController`).

Commands get serial numbers, like LinuxCNC's command channel: ``command()``
returns at once with the serial once the machine accepted the command (it
raises :class:`~cellctl.errors.SupervisorError` when the cell refuses it);
``wait(serial, timeout_s)`` reports completion: ``done`` when the machine
reaches the wait state the command leads to (Start → Execute, Stop → Stopped,
Reset → Idle, …), ``failed`` when another command (an Abort, a Stop, an
interlock) takes the machine elsewhere first, ``timeout`` otherwise.  Homing
and steps complete when the motion ends.

Everything else (the acting states, interlocks, the manual-motion rule,
E-stop → quick stop + Abort, forcing, the ledger) belongs to the cell; this
module only numbers, tracks and reports.  ``status()["attention"]`` lists
what an operator must do, one ``{"what", "do"}`` per finding
(:func:`~cellctl.daemon.attention.operator_attention`).
"""

from __future__ import annotations

import itertools
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, runtime_checkable

from cellctl.cell.build import describe
from cellctl.cell.controller import CellController
from cellctl.daemon.attention import operator_attention
from cellctl.errors import SupervisorError
from cellctl.logs import get_logger
from cellctl.supervisor.packml import STATE_COMPLETE, Command, State, Transition

log = get_logger("daemon.controller")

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


class ApiController:
    """:class:`Controller` on a :class:`~cellctl.cell.controller.CellController`."""

    def __init__(self, cell: CellController, *, log_buffer: Any = None) -> None:
        self.cell = cell
        self.machine = cell.machine
        self.log_buffer = log_buffer
        self._serials = itertools.count(1)
        # Re-entrant: the machine calls _on_transition from inside command().
        self._lock = threading.RLock()
        self._tracked: OrderedDict[int, _Tracked] = OrderedDict()
        self._remove_listener = self.machine.add_listener(self._on_transition)
        #: The plant link's ``status()`` (MQTT, OPC UA), set by the daemon when it started one.
        self.plant_status: Callable[[], dict[str, Any]] | None = None

    # -- reading -----------------------------------------------------------

    def status(self) -> dict[str, Any]:
        """The machine's snapshot, the cell (devices, dry run), manual motion (``joints_deg``,
        ``homed``, ``tool_pose``, ``motion*``, ``jog``), ``inputs`` (the coupler's, with devices;
        ``io_error`` when it does not answer), ``cycle`` (cell mode: ``item``, ``step``,
        ``last_error``, …), ``attention`` and, when the daemon runs a plant link, ``plant``
        (:meth:`cellctl.plant.link.PlantLink.status`)."""
        snapshot = self.machine.snapshot()
        snapshot.update(describe(self.cell))
        snapshot.update(self.cell.motion_status())
        if self.cell.devices is not None:
            try:
                snapshot["inputs"] = self.cell.read_io().get("inputs")
            except Exception as err:  # a silent coupler never hides the status (the attention list names it)
                snapshot["inputs"], snapshot["io_error"] = None, str(err)
        # A stop asked for and not confirmed, and why an acting state cannot complete.
        snapshot["unconfirmed_stops"] = self.cell.unconfirmed_stops()
        snapshot["acting_error"] = self.cell.acting_error
        cycle = self.cell.cycle_status()
        if cycle is not None:
            snapshot["cycle"] = cycle
        calibration = self.cell.calibration_status()
        if calibration is not None:
            snapshot["calibration"] = calibration
        snapshot["attention"] = operator_attention(self.cell)
        if self.plant_status is not None:
            try:
                snapshot["plant"] = self.plant_status()
            except Exception as err:  # the link's trouble never hides the cell's status
                snapshot["plant"] = {"error": f"{type(err).__name__}: {err}"}
        return snapshot

    def items(self, limit: int = 100) -> list[dict[str, Any]]:
        if self.cell.ledger is None:
            return []
        # cellctl.ledger.Ledger: the last ``limit`` items, oldest first.
        return self.cell.ledger.items_as_dicts(limit=limit)

    def logs(self, lines: int = 50) -> list[dict[str, Any]]:
        return self.log_buffer.tail(lines) if self.log_buffer is not None else []

    def item(self, item_id: str) -> dict[str, Any]:
        """One ledger item (the shape of ``items``) with its ``events`` (state changes),
        ``steps`` and ``recognitions``, oldest first."""
        return self.cell.item_history(item_id)

    def transitions(self, limit: int = 100) -> list[dict[str, Any]]:
        """The ledger's last ``limit`` PackML transitions, oldest first (none without a ledger)."""
        if self.cell.ledger is None:
            return []
        return self.cell.ledger.transitions(limit)

    def picture(self, item_id: str, kind: str) -> dict[str, Any]:
        """What the cameras saw of an item, drawn (:class:`cellctl.cell.pictures.Pictures`)."""
        return self.cell.picture(item_id, kind)

    def io(self) -> dict[str, Any]:
        return self.cell.read_io()

    # -- commands ----------------------------------------------------------

    def command(self, name: str, **args: Any) -> int:
        """A PackML command (``start``, ``stop``, …) or ``mode`` (``mode=``)."""
        if name == "mode":
            self.cell.set_mode(args["mode"], source="api")
            return self._immediate(f"mode {args['mode']}")
        cmd = Command.parse(name)
        serial = next(self._serials)
        with self._lock:
            sequence = self.machine.sequence
            acting = self.cell.command(cmd, source=args.get("source", "api"))
            target = STATE_COMPLETE.get(acting, acting)
            # Execute's SC leads to Completing; a command that lands in Execute waits there.
            if acting is State.EXECUTE:
                target = State.EXECUTE
            self._track(_Tracked(serial, cmd.title, target, sequence))
        self._check(serial)
        return serial

    def estop(self) -> int:
        """Stopping is always allowed: quick stop, then Abort unless already aborting/aborted."""
        serial = next(self._serials)
        state = self.machine.state
        with self._lock:
            self._track(_Tracked(serial, "E-stop", State.ABORTED, self.machine.sequence))
        try:
            self.cell.estop()  # its quick-stop error still goes back to the caller, after the Abort
        finally:
            self._check(serial)
            log.warning("estop", serial=serial, state_before=state.title)
        return serial

    def home(self, joint: str | None = None) -> int:
        return self._motion(f"home {joint or 'all'}", lambda done: self.cell.home(joint, done))

    def jog(self, **args: Any) -> int:
        if args.get("stop"):  # ending a jog is always allowed
            self.cell.jog_stop()
            return self._immediate("jog stop")
        if "joint" in args:
            name = args["joint"]
            if args.get("step_deg") is not None:
                step = float(args["step_deg"])
                return self._motion(f"jog {name} {step:+g} deg", lambda done: self.cell.step_joint(name, step, done))
            speed = float(args["speed_deg_s"])
            self.cell.jog_joint(name, speed)  # continuous: each request is a keep-alive
            return self._immediate(f"jog {name} at {speed:+g} deg/s")
        axis, step, frame = args.get("axis"), float(args.get("step")), args.get("frame", "world")
        return self._motion(f"jog {axis} {step:+g} in {frame}",
                            lambda done: self.cell.step_cartesian(axis, step, frame, done))

    def teach(self, name: str) -> dict[str, Any]:
        """The arm's current posture stored as ``name`` (the cell's site file); the reply's
        ``taught`` (posture, old, new, site_file) goes into the audit record too."""
        taught = self.cell.teach(name)
        return {"serial": self._immediate(f"teach {name}"), "taught": taught}

    def calibrate_run(self, request: Any) -> dict[str, Any]:
        """Start ``cellctl calibrate run``; the serial completes when the run ends, its progress
        and result are in ``status()["calibration"]``."""
        box: dict[str, str] = {}
        serial = self._motion("calibrate run", lambda done: box.setdefault("run", self.cell.calibrate_run(request, done)))
        return {"serial": serial, "run": box.get("run")}

    def calibrate_install(self, run: str) -> dict[str, Any]:
        """A finished run's cameras.yaml installed; ``installed`` goes into the audit record too."""
        installed = self.cell.calibrate_install(run)
        return {"serial": self._immediate(f"calibration {run} installed"), "installed": installed}

    def force_output(self, name: str, on: bool) -> int:
        self.cell.force_output(name, bool(on))
        return self._immediate(f"force {name}={int(on)}")

    def resolve_item(self, item_id: str, outcome: str, note: str) -> int:
        """The operator's decision for an item that needs attention (ledger ``resolve``)."""
        self.cell.resolve_item(item_id, outcome, note)
        return self._immediate(f"resolve {item_id} as {outcome}")

    def exchange_boxes(self, note: str) -> int:
        """The operator shipped the full boxes and put empty ones in the rack (a new box set)."""
        number = self.cell.exchange_boxes(note)
        return self._immediate(f"boxes exchanged: box set {number}")

    def wait(self, serial: int, timeout_s: float) -> dict[str, Any]:
        with self._lock:
            tracked = self._tracked.get(serial)
        if tracked is None:
            raise SupervisorError(f"unknown serial {serial}")
        tracked.done.wait(timeout_s)
        outcome = tracked.outcome if tracked.outcome != "pending" else "timeout"
        state = self.machine.state
        result = {"serial": serial, "command": tracked.name, "outcome": outcome, "state": state.title}
        if tracked.target is not None:
            result["target"] = tracked.target.title
        if tracked.reason:
            result["reason"] = tracked.reason
        elif outcome == "timeout":
            result["reason"] = self._not_done_after(tracked, state, timeout_s)
        elif outcome == "done" and tracked.target is not None and state is not tracked.target:
            # Reached, then left at once (an Abort right behind it): say so, never a bare "done".
            result["reason"] = f"reached {tracked.target.title}, then the machine went on to {state.title}"
        return result

    def _not_done_after(self, tracked: _Tracked, state: State, timeout_s: float) -> str:
        """A timeout in words: the state the command waits for, or the motion still running."""
        if tracked.target is not None:
            return f"not in {tracked.target.title} after {timeout_s:g} s (the machine is in {state.title})"
        motion = self.cell.motion_status()
        detail = motion.get("motion_detail") or motion.get("motion") or ""
        running = f" ({detail})" if detail and detail != "idle" else ""
        return f"{tracked.name} still running after {timeout_s:g} s{running}"


    # -- the service ---------------------------------------------------------

    def tick(self) -> None:
        """One period of the daemon's supervisor loop: the cell's supervision check
        (SupervisorError when a thread of the cell died; the watchdog is fed only after it passed)."""
        self.cell.supervise()

    def controlled_stop(self, timeout_s: float = 40.0) -> str:
        """SIGTERM path: the cell's controlled stop (:meth:`CellController.controlled_stop`)."""
        return self.cell.controlled_stop(timeout_s)

    def close(self) -> None:
        """Detach from the machine (the cell is closed by whoever built it)."""
        self._remove_listener()

    # -- internals -----------------------------------------------------------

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

    def _immediate(self, name: str) -> int:
        serial = next(self._serials)
        tracked = _Tracked(serial, name, None, self.machine.sequence)
        tracked.finish("done")
        with self._lock:
            self._track(tracked)
        return serial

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
