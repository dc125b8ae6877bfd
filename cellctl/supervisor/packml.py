"""The PackML state machine of the cell (ISA-TR88.00.02-2015 base state model).

States and commands carry their PackTag numbers (``Status.StateCurrent``,
``Command.CntrlCmd``, ``Status.UnitModeCurrent``) so that they can be
published as they are.  The machine is table driven:

* :data:`TRANSITIONS` maps ``(state, command)`` to the next state;
* :data:`STATE_COMPLETE` maps each acting state to the state its "state
  complete" (SC) leads to.

Anything not in the tables is refused with a :class:`~cellctl.errors.SupervisorError`
that names the state and the commands valid there; nothing is ever silently
ignored.

Which transitions the standard allows
-------------------------------------
* Stop: from every state except Stopping, Stopped, Aborting, Aborted and
  Clearing (those are already stopping, or belong to the abort branch).
* Abort: from every state except Aborting and Aborted.
* Hold: from Execute, and -- the optional "dashed" Hold transitions of the
  2015 model, which this cell uses so that an operator can hold a cell that
  the air-pressure interlock suspended -- from Starting, Suspending, Suspended,
  Unsuspending and Unholding.
* Complete (CntrlCmd 10): Execute -> Completing, the same target as Execute's SC.
* Reset: Stopped -> Resetting and Complete -> Resetting.  Clear: Aborted -> Clearing.

Unit modes
----------
TR88.00.02 leaves the states in which a mode change is allowed to the machine
builder and recommends wait states where the machine is at rest.  This cell
allows a change of unit mode only in Stopped, Idle and Aborted (the machine is
at rest and not in the middle of a held or suspended production run).  Jogging
and homing are allowed only outside Production (:meth:`PackMLMachine.require_manual_motion`).

Threading
---------
Every public method may be called from any thread.  One lock guards the
state; listeners are called after that lock is released, in exactly the order
the transitions happened.  Delivery is serialised by a second lock: the thread
that holds it delivers every queued transition, and a thread that finds it
taken does not wait, so a slow listener (the ledger commits to disk) never
blocks another thread's command -- the interlock loop's Abort returns at once.  A listener that raises is
logged and does not stop the others.  :meth:`PackMLMachine.state_complete`
takes the acting state it completes, so a late SC from a worker that lost a
race against an Abort is refused instead of completing the wrong state.
"""

from __future__ import annotations

import enum
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass

from cellctl.errors import SupervisorError
from cellctl.logs import get_logger

log = get_logger("supervisor.packml")


class State(enum.IntEnum):
    """PackML states, numbered as the PackTag ``StateCurrent``."""

    CLEARING = 1
    STOPPED = 2
    STARTING = 3
    IDLE = 4
    SUSPENDED = 5
    EXECUTE = 6
    STOPPING = 7
    ABORTING = 8
    ABORTED = 9
    HOLDING = 10
    HELD = 11
    UNHOLDING = 12
    SUSPENDING = 13
    UNSUSPENDING = 14
    RESETTING = 15
    COMPLETING = 16
    COMPLETE = 17

    @property
    def title(self) -> str:
        return self.name.capitalize()

    @property
    def is_acting(self) -> bool:
        """Acting states run an action and end with a state complete (SC)."""
        return self in STATE_COMPLETE



def _parse_member(cls, value, what: str, plural: str):
    """A member of the IntEnum ``cls`` from itself, its PackTag number or its name."""
    if isinstance(value, cls):
        return value
    try:
        if isinstance(value, int) and not isinstance(value, bool):
            return cls(value)
        if isinstance(value, str):
            return cls[value.strip().upper()]
    except (KeyError, ValueError):
        pass
    names = ", ".join(member.title for member in cls)
    raise SupervisorError(f"unknown {what} {value!r}; {plural} are {names}")


class Command(enum.IntEnum):
    """PackML commands, numbered as the PackTag ``CntrlCmd``."""

    RESET = 1
    START = 2
    STOP = 3
    HOLD = 4
    UNHOLD = 5
    SUSPEND = 6
    UNSUSPEND = 7
    ABORT = 8
    CLEAR = 9
    COMPLETE = 10

    @property
    def title(self) -> str:
        return self.name.capitalize()

    @classmethod
    def parse(cls, value: "Command | str | int") -> "Command":
        """``"start"``, ``"Start"``, ``2`` or ``Command.START`` -> ``Command.START``.

        >>> Command.parse("unsuspend"), Command.parse(8)
        (<Command.UNSUSPEND: 7>, <Command.ABORT: 8>)
        >>> Command.parse("go")
        Traceback (most recent call last):
        ...
        cellctl.errors.SupervisorError: unknown command 'go'; commands are Reset, Start, Stop, Hold, Unhold, Suspend, Unsuspend, Abort, Clear, Complete
        """
        return _parse_member(cls, value, "command", "commands")


class UnitMode(enum.IntEnum):
    """Unit modes, numbered as the PackTag ``UnitModeCurrent``."""

    PRODUCTION = 1
    MAINTENANCE = 2
    MANUAL = 3

    @property
    def title(self) -> str:
        return self.name.capitalize()

    @classmethod
    def parse(cls, value: "UnitMode | str | int") -> "UnitMode":
        return _parse_member(cls, value, "unit mode", "modes")


S, C = State, Command

_STOPPABLE = set(State) - {S.STOPPING, S.STOPPED, S.ABORTING, S.ABORTED, S.CLEARING}
_ABORTABLE = set(State) - {S.ABORTING, S.ABORTED}
_HOLDABLE = {S.EXECUTE, S.STARTING, S.SUSPENDING, S.SUSPENDED, S.UNSUSPENDING, S.UNHOLDING}

#: (state, command) -> next state.  Everything absent is refused.
TRANSITIONS: Mapping[tuple[State, Command], State] = {
    (S.STOPPED, C.RESET): S.RESETTING,
    (S.COMPLETE, C.RESET): S.RESETTING,
    (S.IDLE, C.START): S.STARTING,
    (S.EXECUTE, C.COMPLETE): S.COMPLETING,
    (S.EXECUTE, C.SUSPEND): S.SUSPENDING,
    (S.SUSPENDED, C.UNSUSPEND): S.UNSUSPENDING,
    (S.HELD, C.UNHOLD): S.UNHOLDING,
    (S.ABORTED, C.CLEAR): S.CLEARING,
    **{(state, C.HOLD): S.HOLDING for state in _HOLDABLE},
    **{(state, C.STOP): S.STOPPING for state in _STOPPABLE},
    **{(state, C.ABORT): S.ABORTING for state in _ABORTABLE},
}

#: Acting state -> the state its state complete (SC) leads to.  Execute is an
#: acting state too: its SC (the production run is done) leads to Completing.
STATE_COMPLETE: Mapping[State, State] = {
    S.STARTING: S.EXECUTE,
    S.EXECUTE: S.COMPLETING,
    S.COMPLETING: S.COMPLETE,
    S.RESETTING: S.IDLE,
    S.HOLDING: S.HELD,
    S.UNHOLDING: S.EXECUTE,
    S.SUSPENDING: S.SUSPENDED,
    S.UNSUSPENDING: S.EXECUTE,
    S.STOPPING: S.STOPPED,
    S.ABORTING: S.ABORTED,
    S.CLEARING: S.STOPPED,
}

#: Wait states in which the unit mode may change (see the module docstring).
MODE_CHANGE_STATES: frozenset[State] = frozenset({S.STOPPED, S.IDLE, S.ABORTED})


def valid_commands(state: State) -> tuple[Command, ...]:
    """The commands accepted in ``state``, in CntrlCmd order.

    >>> [c.title for c in valid_commands(State.EXECUTE)]
    ['Stop', 'Hold', 'Suspend', 'Abort', 'Complete']
    >>> [c.title for c in valid_commands(State.ABORTED)]
    ['Clear']
    """
    return tuple(c for c in Command if (state, c) in TRANSITIONS)


@dataclass(frozen=True)
class Transition:
    """One change of state (or of unit mode), as listeners and the ledger see it."""

    sequence: int
    from_state: State
    to_state: State
    #: The command that caused it; None for a state complete or a mode change.
    command: Command | None
    mode: UnitMode
    source: str
    reason: str
    time_s: float
    #: Set for a unit-mode change (``from_state == to_state`` then).
    from_mode: UnitMode | None = None

    @property
    def kind(self) -> str:
        if self.from_mode is not None:
            return "mode"
        return "command" if self.command is not None else "state_complete"


Listener = Callable[[Transition], None]
Guard = Callable[[State, Command], "str | None"]


class PackMLMachine:
    """The thread-safe PackML state machine.

    >>> m = PackMLMachine()
    >>> m.command("reset"); m.state_complete(State.RESETTING); m.state
    <State.RESETTING: 15>
    <State.IDLE: 4>
    <State.IDLE: 4>
    >>> m.command("unhold")
    Traceback (most recent call last):
    ...
    cellctl.errors.SupervisorError: Unhold refused in state Idle; valid commands there: Start, Stop, Abort
    """

    def __init__(
        self,
        *,
        initial: State = State.STOPPED,
        mode: UnitMode = UnitMode.PRODUCTION,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self._lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        self._deliver_lock = threading.RLock()
        self._state = State(initial)
        self._mode = UnitMode(mode)
        self._clock = clock
        self._sequence = 0
        self._since_s = clock()
        self._listeners: list[Listener] = []
        self._guards: list[Guard] = []
        self._pending: deque[Transition] = deque()

    # -- reading -----------------------------------------------------------

    @property
    def state(self) -> State:
        return self._state

    @property
    def mode(self) -> UnitMode:
        return self._mode

    @property
    def sequence(self) -> int:
        """Number of transitions so far (a change counter for pollers)."""
        return self._sequence

    def snapshot(self) -> dict[str, object]:
        """State, mode and the valid commands, consistent with each other."""
        with self._lock:
            state, mode, seq, since = self._state, self._mode, self._sequence, self._since_s
        return {
            "state": state.title,
            "state_current": int(state),
            "unit_mode": mode.title,
            "unit_mode_current": int(mode),
            "sequence": seq,
            "in_state_s": max(0.0, self._clock() - since),
            "valid_commands": [c.title for c in valid_commands(state)],
        }

    def valid_commands(self) -> tuple[Command, ...]:
        return valid_commands(self._state)

    # -- listeners and guards ---------------------------------------------

    def add_listener(self, listener: Listener) -> Callable[[], None]:
        """Call ``listener(transition)`` after every transition; returns a remover."""
        with self._lock:
            self._listeners.append(listener)

        def remove() -> None:
            with self._lock:
                if listener in self._listeners:
                    self._listeners.remove(listener)

        return remove

    def add_guard(self, guard: Guard) -> Callable[[], None]:
        """``guard(state, command)`` returns a refusal reason or None.

        Guards veto commands the table allows (the interlocks refuse Reset
        while the E-stop chain is open).  Stop and Abort are never vetoed:
        stopping must always be possible.  A guard runs with the state lock
        held: it must be quick and must not call the machine.
        """
        with self._lock:
            self._guards.append(guard)

        def remove() -> None:
            with self._lock:
                if guard in self._guards:
                    self._guards.remove(guard)

        return remove

    # -- changing ----------------------------------------------------------

    def command(self, command: Command | str | int, *, source: str = "operator", reason: str = "") -> State:
        """Apply ``command``; returns the new state or raises SupervisorError."""
        cmd = Command.parse(command)
        with self._lock:
            state = self._state
            target = TRANSITIONS.get((state, cmd))
            if target is None:
                raise SupervisorError(self._refusal(cmd, state))
            if cmd not in (Command.STOP, Command.ABORT):
                for guard in list(self._guards):
                    why = guard(state, cmd)
                    if why:
                        raise SupervisorError(f"{cmd.title} refused in state {state.title}: {why}")
            self._move(target, cmd, source, reason)
        self._deliver()
        return target

    def state_complete(self, acting: State, *, source: str = "machine", reason: str = "") -> State:
        """State complete (SC) of the acting state ``acting``.

        Refused when the machine is no longer in ``acting`` (an Abort or Stop
        won the race) or when ``acting`` is a wait state.
        """
        acting = State(acting)
        with self._lock:
            state = self._state
            if state is not acting:
                raise SupervisorError(
                    f"state complete of {acting.title} refused: the machine is in {state.title}"
                )
            target = STATE_COMPLETE.get(state)
            if target is None:
                raise SupervisorError(f"state complete refused: {state.title} is a wait state")
            self._move(target, None, source, reason)
        self._deliver()
        return target

    def set_mode(self, mode: UnitMode | str | int, *, source: str = "operator") -> UnitMode:
        """Change the unit mode; only in Stopped, Idle or Aborted."""
        new = UnitMode.parse(mode)
        with self._lock:
            state = self._state
            if state not in MODE_CHANGE_STATES:
                allowed = ", ".join(s.title for s in sorted(MODE_CHANGE_STATES))
                raise SupervisorError(
                    f"unit mode change to {new.title} refused in state {state.title}; "
                    f"allowed only in {allowed}"
                )
            old = self._mode
            if new is old:
                return new
            self._mode = new
            self._sequence += 1
            self._pending.append(
                Transition(self._sequence, state, state, None, new, source, f"mode {old.title} -> {new.title}",
                           self._clock(), from_mode=old)
            )
            self._changed.notify_all()
        self._deliver()
        return new

    def require_manual_motion(self, what: str = "jogging") -> None:
        """Jogging and homing are refused in Production mode and while producing."""
        with self._lock:
            mode, state = self._mode, self._state
        if mode is UnitMode.PRODUCTION:
            raise SupervisorError(f"{what} refused in unit mode Production; switch to Maintenance or Manual")
        if state not in MODE_CHANGE_STATES:
            allowed = ", ".join(s.title for s in sorted(MODE_CHANGE_STATES))
            raise SupervisorError(f"{what} refused in state {state.title}; allowed only in {allowed}")

    def wait_for(self, states: Iterable[State], timeout_s: float) -> State:
        """Block until the state is one of ``states``; returns it, or raises
        SupervisorError after ``timeout_s``."""
        wanted = frozenset(states)
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while self._state not in wanted:
                left = deadline - time.monotonic()
                if left <= 0:
                    names = ", ".join(s.title for s in sorted(wanted))
                    raise SupervisorError(f"timed out after {timeout_s} s waiting for {names}; in {self._state.title}")
                self._changed.wait(left)
            return self._state

    def wait_change(self, sequence: int, timeout_s: float) -> int:
        """Block until :attr:`sequence` differs from ``sequence`` or the timeout."""
        deadline = time.monotonic() + timeout_s
        with self._changed:
            while self._sequence == sequence:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._changed.wait(left)
            return self._sequence

    # -- internals ---------------------------------------------------------

    def _refusal(self, cmd: Command, state: State) -> str:
        valid = ", ".join(c.title for c in valid_commands(state)) or "none"
        return f"{cmd.title} refused in state {state.title}; valid commands there: {valid}"

    def _move(self, target: State, cmd: Command | None, source: str, reason: str) -> None:
        # Called with self._lock held.
        old = self._state
        self._state = target
        self._sequence += 1
        now = self._clock()
        self._since_s = now
        self._pending.append(Transition(self._sequence, old, target, cmd, self._mode, source, reason, now))
        self._changed.notify_all()

    def _deliver(self) -> None:
        # Whoever holds the delivery lock drains the queue, which was filled in
        # transition order under the state lock; a thread that finds the lock
        # taken leaves its transition to that thread instead of waiting for a
        # slow listener.  The re-check after release closes the gap between the
        # holder's last look at the queue and its release.
        while True:
            if not self._deliver_lock.acquire(blocking=False):
                return
            try:
                while True:
                    with self._lock:
                        if not self._pending:
                            break
                        transition = self._pending.popleft()
                        listeners = list(self._listeners)
                    for listener in listeners:
                        try:
                            listener(transition)
                        except Exception as err:  # a listener must not break the machine
                            log.error("listener_failed", listener=repr(listener), error=str(err),
                                      transition=transition.sequence)
            finally:
                self._deliver_lock.release()
            with self._lock:
                if not self._pending:
                    return


Action = Callable[[], None]
ErrorHook = Callable[[State, BaseException], None]


def run_acting_state(machine: PackMLMachine, actions: Mapping[State, Action], *, source: str = "machine",
                     on_error: ErrorHook | None = None) -> bool:
    """Run the action of the current acting state, then complete it (SC).

    Execute is left alone (the cycle worker owns it).  An action that raises
    aborts the machine with the error as the reason.  Aborting is completed
    only when its action succeeded: a stop that was not confirmed must not
    look like one that was, so the machine stays in Aborting and the caller
    runs the action again.  ``on_error(state, error)`` is told every failure
    (the cell shows it in ``status``).  Returns True if a state was completed.
    """
    state = machine.state
    if not state.is_acting or state is State.EXECUTE:
        return False
    action = actions.get(state)
    try:
        if action is not None:
            action()
    except Exception as err:
        log.error("acting_state_failed", state=state.title, error=str(err))
        if on_error is not None:
            on_error(state, err)
        if state is not State.ABORTING:
            try:
                machine.command(Command.ABORT, source=source, reason=f"{state.title} action failed: {err}")
            except SupervisorError as refused:
                log.info("acting_state_abort_refused", state=state.title, error=str(refused))
        return False
    try:
        machine.state_complete(state, source=source)
    except SupervisorError:
        return False  # a command (Abort, Stop, Hold) moved the machine meanwhile
    return True
