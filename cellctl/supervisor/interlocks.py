"""Interlocks: E-stop chain, guard door and air pressure -> PackML commands.

The logic is a pure function of successive IO snapshots
(:meth:`InterlockLogic.update`): given the inputs now, the inputs one tick
ago (kept inside the object) and the machine state, it returns the commands
for the state machine and the safety outputs.  No I/O, no threads, no clock
of its own, so every sequence of inputs can be tested directly.

Rules
-----
* E-stop chain open or door open -> Abort at once (unless already Aborting or
  Aborted).  While either is open the outputs ask for a safe stop: drives
  quick-stop (CiA 402 controlword "quick stop", 0x6040 bit 2 low), the
  conveyor stops, and the vacuum valves KEEP their state, so an item held by
  the suction pads is not dropped on the belt or an operator's hand.
* A trip latches.  It is acknowledged only by a rising edge of the reset
  button (pressed now, released one tick ago) while the chain and the door
  are both closed; a button held down while the chain closes, or a button
  stuck at "pressed", is not an edge.  The edge in Aborted issues Clear; in
  Stopped or Complete it issues Reset.  Software Clear/Reset while the inputs
  are unhealthy or the trip is not acknowledged is refused by
  :meth:`InterlockLogic.guard`, which the machine calls for every command.
* Air pressure low in Execute -> Suspend.  The cell resumes (Unsuspend) by
  itself only after the pressure has been OK without a single dip for
  ``pressure_stable_s`` (hysteresis in time: a flickering pressure switch
  does not bounce the cell between Execute and Suspended).  Start, Unhold and
  Unsuspend are refused while the pressure is low or not yet stable.

Threading model
---------------
:class:`InterlockLoop` runs the logic in its own thread (``cellctl-interlocks``)
at a fixed period (5 ms by default, deadline scheduled so the period does
not drift; a late tick is counted as an overrun and the schedule restarts
from now).  Each tick reads the inputs, applies the safety outputs FIRST,
then issues the commands, so the quick stop never waits for the state
machine or its listeners.  The cycle worker (recognition, image grabs,
motion) runs in a different thread and shares nothing with this loop but the
thread-safe :class:`~cellctl.supervisor.packml.PackMLMachine`; slow work there
can never delay an interlock tick.  The servo stream has its own thread in the
servo driver.  A read of the inputs that fails counts as "unhealthy" (fail
safe): the cell aborts rather than run blind.  Threads share the GIL: a
pure-Python busy thread can delay a tick by up to ``sys.getswitchinterval()``
(5 ms by default), so the daemon should lower it to 0.5 ms or run recognition
in a worker process (figures in docs/supervisor-timing.md).

>>> logic = InterlockLogic(InterlockConfig(pressure_stable_s=1.0))
>>> ok = IoSnapshot(estop_chain_closed=True, door_closed=True, air_pressure_ok=True, reset_pressed=False)
>>> logic.update(ok, State.EXECUTE, 0.0).commands
()
>>> r = logic.update(ok._replace(estop_chain_closed=False), State.EXECUTE, 0.005)
>>> r.commands, r.outputs.quick_stop_drives, r.outputs.keep_vacuum_valves, r.reason
((<Command.ABORT: 8>,), True, True, 'E-stop chain open')
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

from cellctl.errors import ConfigError, SupervisorError
from cellctl.logs import get_logger
from cellctl.supervisor.packml import Command, PackMLMachine, State

log = get_logger("supervisor.interlocks")


class IoSnapshot(NamedTuple):
    """The safety-relevant inputs at one instant (True = healthy / pressed)."""

    estop_chain_closed: bool
    door_closed: bool
    air_pressure_ok: bool
    reset_pressed: bool

    @classmethod
    def from_inputs(cls, inputs) -> "IoSnapshot":
        """From a :class:`drivers.io.codec.IOInputs` (``DigitalIO.read_inputs()``).

        >>> from types import SimpleNamespace as Inputs
        >>> IoSnapshot.from_inputs(Inputs(estop_healthy=True, door_closed=False, air_pressure_ok=True, reset_button=False))
        IoSnapshot(estop_chain_closed=True, door_closed=False, air_pressure_ok=True, reset_pressed=False)
        """
        return cls(bool(inputs.estop_healthy), bool(inputs.door_closed), bool(inputs.air_pressure_ok),
                   bool(inputs.reset_button))


#: What a failed read of the inputs counts as: everything unhealthy.
FAIL_SAFE = IoSnapshot(estop_chain_closed=False, door_closed=False, air_pressure_ok=False, reset_pressed=False)


class SafetyOutputs(NamedTuple):
    """What the outputs must do now."""

    quick_stop_drives: bool
    stop_conveyor: bool
    #: Leave the vacuum valves as they are (an item held stays held).
    keep_vacuum_valves: bool

    @property
    def safe_stop(self) -> bool:
        return self.quick_stop_drives


_RUN = SafetyOutputs(False, False, False)
_SAFE_STOP = SafetyOutputs(True, True, True)


class InterlockResult(NamedTuple):
    commands: tuple[Command, ...]
    outputs: SafetyOutputs
    #: True on the first tick of a safe stop (act once on edges, not every 5 ms).
    safe_stop_begins: bool
    #: What happened this tick, for the log: "estop_open", "reset_edge", ...
    events: tuple[str, ...]
    reason: str


@dataclass(frozen=True)
class InterlockConfig:
    #: Air pressure must be OK this long, without a dip, before Unsuspend.
    pressure_stable_s: float = 2.0
    #: Period of the interlock thread.
    period_s: float = 0.005

    def __post_init__(self) -> None:
        if not self.pressure_stable_s >= 0:
            raise ConfigError(f"interlocks.pressure_stable_s: must be >= 0 (got {self.pressure_stable_s})")
        if not 0 < self.period_s <= 1.0:
            raise ConfigError(f"interlocks.period_s: must be in (0, 1] (got {self.period_s})")


_RESTING_ABORT = frozenset({State.ABORTING, State.ABORTED})
_PRODUCTION_ENTRY = frozenset({Command.START, Command.UNHOLD, Command.UNSUSPEND})


class InterlockLogic:
    """Successive IO snapshots -> commands and safety outputs (pure logic)."""

    def __init__(self, config: InterlockConfig | None = None) -> None:
        self.config = config or InterlockConfig()
        self._lock = threading.Lock()
        self._previous: IoSnapshot | None = None
        self._tripped = False
        self._trip_reason = ""
        self._safety_ok = False
        self._pressure_ok_since: float | None = None
        self._now_s = 0.0
        self._suspended_by_pressure = False

    # -- state the guard and the tests read --------------------------------

    @property
    def tripped(self) -> bool:
        """A safety trip happened and is not acknowledged by the reset button."""
        return self._tripped

    @property
    def suspended_by_pressure(self) -> bool:
        return self._suspended_by_pressure

    def pressure_stable(self) -> bool:
        with self._lock:
            return self._pressure_stable_locked()

    def _pressure_stable_locked(self) -> bool:
        since = self._pressure_ok_since
        return since is not None and self._now_s - since >= self.config.pressure_stable_s

    # -- the logic ----------------------------------------------------------

    def update(self, inputs: IoSnapshot, state: State, now_s: float) -> InterlockResult:
        """One tick: ``inputs`` read at ``now_s`` while the machine is in ``state``."""
        with self._lock:
            previous, self._previous = self._previous, inputs
            self._now_s = now_s
            events: list[str] = []
            commands: list[Command] = []
            reason = ""

            safety_ok = inputs.estop_chain_closed and inputs.door_closed
            was_ok = self._safety_ok
            self._safety_ok = safety_ok
            # A rising edge needs a released button on the tick before.
            reset_edge = inputs.reset_pressed and previous is not None and not previous.reset_pressed

            if inputs.air_pressure_ok:
                if self._pressure_ok_since is None:
                    self._pressure_ok_since = now_s
            else:
                self._pressure_ok_since = None

            if not safety_ok:
                reason = "E-stop chain open" if not inputs.estop_chain_closed else "door open"
                events.append("estop_open" if not inputs.estop_chain_closed else "door_open")
                self._tripped = True
                self._trip_reason = reason
                self._suspended_by_pressure = False
                if state not in _RESTING_ABORT:
                    commands.append(Command.ABORT)
                if reset_edge:
                    events.append("reset_refused")
                return InterlockResult(tuple(commands), _SAFE_STOP, was_ok or previous is None,
                                       tuple(events), reason)

            if reset_edge:
                events.append("reset_edge")
                if state is State.ABORTED:
                    commands.append(Command.CLEAR)
                    self._tripped = False
                    reason = "reset button"
                elif state in (State.STOPPED, State.COMPLETE):
                    commands.append(Command.RESET)
                    reason = "reset button"

            if not inputs.air_pressure_ok:
                if state is State.EXECUTE:
                    commands.append(Command.SUSPEND)
                    self._suspended_by_pressure = True
                    reason = "air pressure low"
                    events.append("pressure_low")
            elif self._suspended_by_pressure:
                if state is State.SUSPENDED and self._pressure_stable_locked():
                    commands.append(Command.UNSUSPEND)
                    self._suspended_by_pressure = False
                    reason = f"air pressure OK for {self.config.pressure_stable_s} s"
                    events.append("pressure_restored")
            if self._suspended_by_pressure and state not in (State.EXECUTE, State.SUSPENDING, State.SUSPENDED):
                # Someone else (operator Stop/Hold/Abort) took the cell out of
                # the suspension; do not resume it behind their back.
                self._suspended_by_pressure = False

            return InterlockResult(tuple(commands), _RUN, False, tuple(events), reason)

    def guard(self, state: State, command: Command) -> str | None:
        """Veto for :meth:`PackMLMachine.add_guard`: refuse what the inputs forbid."""
        with self._lock:
            previous = self._previous
            if previous is None:
                if command in (Command.RESET, Command.CLEAR, *_PRODUCTION_ENTRY):
                    return "the interlock inputs have not been read yet"
                return None
            if command in (Command.RESET, Command.CLEAR, *_PRODUCTION_ENTRY) and not self._safety_ok:
                return ("E-stop chain open" if not previous.estop_chain_closed else "door open")
            if command is Command.CLEAR and self._tripped:
                return f"safety trip ({self._trip_reason}) not acknowledged; press the reset button"
            if command in _PRODUCTION_ENTRY:
                if not previous.air_pressure_ok:
                    return "air pressure low"
                if command is Command.UNSUSPEND and not self._pressure_stable_locked():
                    return f"air pressure not yet stable for {self.config.pressure_stable_s} s"
            return None


class SafeStop:
    """The ``apply_outputs`` of a cell with devices: the safe stop, retried until
    confirmed, and escalated when the drives do not confirm it.

    On the first tick of a safe stop every part is tried: the drives' quick stop
    (``quick_stop()`` returns only once every drive confirmed it from its own
    statusword) and the belt stop.  With ``request_quick_stop`` (sends the stop
    without waiting) the drives' stop goes out first, then the belt is stopped,
    then the drives' confirmation is awaited: the belt never waits for the
    drives' confirmation deadline.  Any exception from a part means "not
    confirmed": while the inputs still ask for the safe stop, the unconfirmed
    parts are tried again every ``retry_s`` until they succeed.  When the
    drives' stop is not confirmed, the next layer acts at once: the STO request
    on the I/O coupler (``request_sto``, where the cell has one) and the belt
    stop.  :attr:`unconfirmed` names what is still not confirmed and why
    (``status`` shows it); the vacuum valves are never touched (a held item stays
    held).  A failed round raises SupervisorError for the loop to record.
    """

    def __init__(self, quick_stop: Callable[[], None] | None, stop_conveyor: Callable[[], None], *,
                 request_quick_stop: Callable[[], None] | None = None,
                 request_sto: Callable[[], None] | None = None, retry_s: float = 0.1,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._parts: dict[str, Callable[[], None]] = {}
        self._request_drives = request_quick_stop if quick_stop is not None else None
        if self._request_drives is None and quick_stop is not None:
            self._parts["drives"] = quick_stop  # sent and confirmed before the belt
        self._parts["belt"] = stop_conveyor
        if self._request_drives is not None:
            self._parts["drives"] = quick_stop  # already sent: only its confirmation is awaited
        self._request_sto = request_sto
        self.retry_s = retry_s
        self._clock = clock
        self._lock = threading.Lock()
        self._pending: dict[str, str] = {}
        self._next_s = 0.0
        self._since_s = 0.0
        self._escalated = False
        #: Seconds from the first try to the last part confirmed, of the last safe stop.
        self.confirmed_after_s: float | None = None

    @property
    def unconfirmed(self) -> dict[str, str]:
        """Part ("drives", "belt", "sto request") -> why it is not confirmed; {} when all are."""
        with self._lock:
            return dict(self._pending)

    def __call__(self, result: InterlockResult) -> None:
        now = self._clock()
        with self._lock:
            if result.safe_stop_begins:
                self._pending = dict.fromkeys(self._parts, "not tried yet")
                self._next_s, self._since_s, self._escalated = now, now, False
                self.confirmed_after_s = None
            if not result.outputs.safe_stop:
                if self._pending:  # the chain closed first: the Aborting action confirms the rest
                    log.warning("safe_stop_left_unconfirmed", unconfirmed=dict(self._pending))
                    self._pending = {}
                return
            if not self._pending or now < self._next_s:
                return
            pending = list(self._pending)
        errors: dict[str, str] = {}
        if "drives" in pending and self._request_drives is not None:
            errors.update(self._try("drives", self._request_drives))  # never waits
        for name in [part for part in self._parts if part in pending]:  # the parts' order
            errors.update(self._try(name, self._parts[name]))
        if "drives" in errors and (not self._escalated or "sto request" in pending):
            # The drives did not confirm: the next layer, the STO request and the belt stop.
            escalation = self._try("sto request", self._request_sto) if self._request_sto is not None else {}
            if "belt" not in errors and "belt" not in pending:
                escalation.update(self._try("belt", self._parts["belt"]))
            errors.update(escalation)
            self._escalated = "sto request" not in escalation
            log.error("safe_stop_escalated", sto_requested=self._request_sto is not None and self._escalated,
                      errors=errors)
        with self._lock:
            first = all(v == "not tried yet" for v in self._pending.values())
            self._pending = errors
            self._next_s = now + self.retry_s
            if not errors:
                self.confirmed_after_s = self._clock() - self._since_s
        if errors:
            if first:
                log.error("safe_stop_not_confirmed", unconfirmed=errors)
            raise SupervisorError("safe stop not confirmed: " + "; ".join(f"{k}: {v}" for k, v in errors.items()))
        if not first:
            log.warning("safe_stop_confirmed_after_retries", seconds=round(self.confirmed_after_s, 3))

    @staticmethod
    def _try(name: str, action: Callable[[], None]) -> dict[str, str]:
        try:
            action()
        except Exception as err:  # any failure of a stop is "not confirmed"
            return {name: f"{type(err).__name__}: {err}"}
        return {}


@dataclass
class LoopStats:
    ticks: int = 0
    overruns: int = 0
    read_failures: int = 0
    max_tick_s: float = 0.0
    last_error: str = ""


class InterlockLoop:
    """Runs :class:`InterlockLogic` in its own thread at a fixed period.

    ``read_inputs()`` returns an :class:`IoSnapshot` (any exception counts as
    :data:`FAIL_SAFE`); ``apply_outputs(result)`` drives the outputs and is
    called before the commands are issued.  Use as a context manager, or
    :meth:`start` / :meth:`stop`.  :meth:`tick` runs one iteration in the
    caller's thread (tests, single-step debugging).
    """

    def __init__(
        self,
        machine: PackMLMachine,
        logic: InterlockLogic,
        read_inputs: Callable[[], IoSnapshot],
        apply_outputs: Callable[[InterlockResult], None] | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        name: str = "cellctl-interlocks",
    ) -> None:
        self.machine = machine
        self.logic = logic
        self._read = read_inputs
        self._apply = apply_outputs
        self._clock = clock
        self._name = name
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._remove_guard = machine.add_guard(logic.guard)
        self.stats = LoopStats()
        self._last_events: tuple[str, ...] = ()

    def tick(self) -> InterlockResult:
        started = time.perf_counter()
        unreadable = ""
        try:
            inputs = self._read()
        except Exception as err:  # fail safe: an unreadable input is an open chain
            self.stats.read_failures += 1
            self.stats.last_error = f"inputs unreadable: {err}"
            log.error("interlock_inputs_unreadable", error=str(err))
            inputs = FAIL_SAFE
            unreadable = str(err)
        result = self.logic.update(inputs, self.machine.state, self._clock())
        if unreadable and result.commands:
            # Say why: the operator looks for a pressed E-stop otherwise.
            result = result._replace(reason=f"safety inputs unreadable, treated as an open E-stop chain ({unreadable})")
        # The machine first: Abort is an in-memory transition that stops the cycle
        # from commanding motion at once, while the output round below may wait
        # for a confirmation deadline or a silent coupler's timeout.
        for command in result.commands:
            try:
                self.machine.command(command, source="interlock", reason=result.reason)
            except SupervisorError as err:  # another thread moved the machine first
                log.info("interlock_command_refused", command=command.title, error=str(err))
        if self._apply is not None:
            try:
                self._apply(result)
            except Exception as err:  # logged when it changes (a retried stop fails every retry)
                error = f"outputs failed: {err}"
                if error != self.stats.last_error:
                    log.error("interlock_outputs_failed", error=str(err))
                self.stats.last_error = error
        # An open chain repeats its event every tick (100 Hz): log changes and commands only.
        if result.events and (result.commands or result.events != self._last_events):
            log.info("interlock", events=list(result.events), reason=result.reason,
                     commands=[c.title for c in result.commands])
        elif self._last_events and not result.events:
            log.info("interlock_clear", was=list(self._last_events))
        self._last_events = result.events
        self.stats.ticks += 1
        self.stats.max_tick_s = max(self.stats.max_tick_s, time.perf_counter() - started)
        return result

    def _run(self) -> None:
        period = self.logic.config.period_s
        deadline = time.monotonic()
        while not self._stop.is_set():
            self.tick()
            deadline += period
            wait = deadline - time.monotonic()
            if wait < 0:
                self.stats.overruns += 1
                deadline = time.monotonic()
                wait = 0.0
            if self._stop.wait(wait):
                break

    @property
    def alive(self) -> bool:
        """True while the loop's thread runs (the daemon's watchdog gate)."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> "InterlockLoop":
        if self._thread is not None:
            raise SupervisorError("interlock loop already started")
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=self._name, daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout_s: float = 2.0) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout_s)
            if thread.is_alive():
                raise SupervisorError(f"interlock loop did not stop within {timeout_s} s")

    def close(self) -> None:
        """Stop the thread and remove the guard from the machine."""
        self.stop()
        self._remove_guard()

    def __enter__(self) -> "InterlockLoop":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
