"""The PA-10 servo link, in the supervisor's language (radians, seconds).

Usage (the motion engineer's view)::

    link = CanopenServoLink(ServoConfig.from_url("virtual://cell"))
    link.connect()                         # NMT, SDO configuration, cycle thread
    link.enable(timeout_s=2.0)             # every joint to OPERATION_ENABLED
    link.home("S1", method=37)             # drive-side homing, one joint at a time
    q0 = link.positions_rad()              # np.ndarray(7), S1..W2

    def source(cycle_index: int, t_s: float) -> np.ndarray | None:
        return trajectory.sample(t_s)       # 7 joint angles in rad, or None = hold
    link.start_stream(source)
    link.wait_stream(timeout_s=10.0)       # True once the source raised StopIteration
    link.stop_stream()
    link.quick_stop()                      # sent at once; returns once every drive confirmed it
    link.close()

States
    :meth:`states` gives per joint the CiA 402 power state, the error code
    (0x603F), the brake (0x2001), homed/position valid (statusword bit 15,
    lost when the drive loses power), STO (bit 14) and whether its heartbeat
    is alive.

Quick stop: confirmed, never assumed
    :meth:`quick_stop` sends the quick-stop controlword at once and then
    waits, at most ``quick_stop_confirm_s`` real seconds, until every drive's
    own statusword, received after the request, shows a stopped state
    (``cia402.STOPPED_STATES``: quick stop active, switch on disabled, fault
    reaction active or fault).  Until then the cycle thread sends the quick
    stop again every period (a lost RPDO, a busy or swapped bus, a transmit
    error).  It returns only when confirmed; otherwise it raises
    :class:`~drivers.errors.StopNotConfirmedError` naming the drives (e.g.
    "stop not confirmed on S2, E1"), also at once on a closed link, so the
    layer above escalates (the safety output, STO).  Loops that must not
    block (an interlock tick, a stream source on the cycle thread) call
    :meth:`request_quick_stop` and later :meth:`unconfirmed_stops` /
    :meth:`stop_confirmed`.  The request stands until :meth:`enable`.

Errors
    NotConnectedError (link or one joint's heartbeat down), DriverTimeoutError
    (no answer within ``timeout_s``), DeviceFaultError (drive fault: names the
    joint and 0x603F), ProtocolError (garbage on the wire), CommandRefusedError
    (a command not valid now, e.g. streaming while a joint is disabled),
    StopNotConfirmedError (a quick stop the drives did not confirm).

Backends fill the hooks ``_open``, ``_close``, ``_transmit``, ``_service``,
``_write_object`` and ``_read_object``; :class:`ServoLink` owns the power
state machine, the quick stop, timeouts, unit checks and logging; the cycle
thread and the setpoint stream are :mod:`drivers.servo.cycle`, drive-side
homing :mod:`drivers.servo.homing`.

Life cycle: the constructor opens nothing and starts no thread;
:meth:`ServoLink.connect` opens the bus, configures the drives and starts the
cycle thread; :meth:`ServoLink.close` stops and joins it; ``with link:`` =
connect … close.
"""

from __future__ import annotations

import math
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Iterable, Protocol

import numpy as np

from drivers.errors import (
    CommandRefusedError,
    DeviceFaultError,
    DriverError,
    DriverTimeoutError,
    NotConnectedError,
    StopNotConfirmedError,
)
from drivers.logs import get_logger
from drivers.servo import cia402
from drivers.servo.cia402 import PowerState
from drivers.servo.config import ServoConfig
from drivers.servo.cycle import SetpointCycle, SetpointSource
from drivers.servo.homing import DriveHoming

class Clock(Protocol):
    def now(self) -> float: ...


class _ScaledClock:
    """time.monotonic() × ``speed`` (``ServoConfig.clock_speed``)."""

    def __init__(self, speed: float = 1.0) -> None:
        self.speed = speed

    def now(self) -> float:
        return time.monotonic() * self.speed


@dataclass(frozen=True)
class JointState:
    name: str
    node: int
    power_state: PowerState
    fault_code: int  # 0x603F, 0 = none
    brake_engaged: bool
    homed: bool  # position valid: homed since the drive's last power-up
    sto_active: bool  # E-stop chain open: the drive refuses enable
    connected: bool  # heartbeat alive
    mode: int  # modes of operation display (0x6061)

    @property
    def fault_text(self) -> str:
        return cia402.ERROR_MESSAGES.get(self.fault_code, f"error code 0x{self.fault_code:04X}")


class ServoLink(SetpointCycle, DriveHoming, ABC):
    """Seven CiA 402 joint drives behind one bus; see the module docstring."""

    def __init__(self, config: ServoConfig | None = None, *, clock: Clock | None = None) -> None:
        self.config = config or ServoConfig()
        self.clock = clock or _ScaledClock(self.config.clock_speed)
        self.joint_names = [joint.name for joint in self.config.joints]
        self.device = f"servo[{self.config.url()}]"
        self.log = get_logger(__name__, url=self.config.url())
        n = len(self.joint_names)
        self._scales = [joint.scale for joint in self.config.joints]
        self._counts_per_rad = np.array([s.counts_per_rad for s in self._scales])
        self._min_rad = np.array([j.min_rad for j in self.config.joints])
        self._max_rad = np.array([j.max_rad for j in self.config.joints])
        self._max_velocity = np.array([j.max_velocity_rad_s for j in self.config.joints])
        self._lock = threading.RLock()
        self._tx_lock = threading.Lock()
        self._changed = threading.Condition(self._lock)
        # Feedback, written by the backend from TPDOs and heartbeats.
        self._statusword = [0] * n
        self._position_counts = [0] * n
        self._velocity_counts = [0] * n
        self._mode_display = [0] * n
        self._error_code = [0] * n
        self._brake = [True] * n
        self._connected = [False] * n
        self._feedback_seen = [False] * n
        self._feedback_count = [0] * n  # TPDO1s received: a confirmation must be newer than the request
        # Quick stop request: per joint, the TPDO1 count at the request (None: no request standing).
        self._stop_request: list[int] | None = None
        # Commands, read by the cycle thread.
        self._desired = [PowerState.SWITCH_ON_DISABLED] * n
        # The streaming mode each drive is configured for (CSP or IP), and the mode commanded now.
        self._operating_mode = [cia402.operation_mode(joint.operation_mode) for joint in self.config.joints]
        self._mode = list(self._operating_mode)
        self._homing_start = [False] * n
        self._fault_reset_cycles = [0] * n
        self._setpoint_counts = [0] * n
        self._setpoint_rad = np.zeros(n)
        # Stream.
        self._source: SetpointSource | None = None
        self._stream_cycle = 0
        self._stream_t0 = 0.0
        self._stream_last_t = 0.0
        self._stream_done = threading.Event()
        self.stream_error: Exception | None = None
        # Cycle thread.
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._is_open = False
        self.cycles = 0
        self.overruns = 0

    # ------------------------------------------------------------------ hooks
    @abstractmethod
    def _open(self, deadline: float) -> None:
        """Open the bus, configure the drives (SDO, PDO, heartbeat), start them,
        all before ``deadline`` (time.monotonic())."""

    @abstractmethod
    def _close(self) -> None:
        """Stop the drives' PDOs where possible and release the bus."""

    @abstractmethod
    def _transmit(self, frames: list[tuple[int, int, int]], *, sync: bool) -> None:
        """Send one (controlword, target counts, mode) per joint, then SYNC if ``sync``."""

    @abstractmethod
    def _service(self, now_real_s: float) -> None:
        """Once per cycle: master heartbeat, heartbeat supervision, reconnect."""

    @abstractmethod
    def _write_object(self, joint: int, index: int, subindex: int, data: bytes, timeout_s: float) -> None:
        """SDO download to one drive."""

    @abstractmethod
    def _read_object(self, joint: int, index: int, subindex: int, timeout_s: float) -> bytes:
        """SDO upload from one drive."""

    # -------------------------------------------------- feedback (backend side)
    def _on_tpdo1(self, joint: int, statusword: int, position_counts: int, mode: int) -> None:
        self._statusword[joint] = statusword
        self._position_counts[joint] = position_counts
        self._mode_display[joint] = mode
        self._feedback_seen[joint] = True
        self._feedback_count[joint] += 1

    def _on_tpdo2(self, joint: int, velocity_counts_s: int, error_code: int, brake: bool) -> None:
        self._velocity_counts[joint] = velocity_counts_s
        self._error_code[joint] = error_code
        self._brake[joint] = brake

    def _set_connected(self, joint: int, connected: bool, reason: str = "") -> None:
        if self._connected[joint] == connected:
            return
        self._connected[joint] = connected
        name = self.joint_names[joint]
        if connected:
            self.log.info("joint heartbeat back", joint=name)
        else:
            self.log.warning("joint heartbeat lost", joint=name, reason=reason)
            self._feedback_seen[joint] = False
            self._abort_stream(NotConnectedError(f"joint {name}: {reason or 'heartbeat lost'}", device=self.device))

    # ------------------------------------------------------------- lifecycle
    def connect(self, timeout_s: float | None = None) -> None:
        """Open the bus, configure and start the drives, wait for their first
        feedback; all within ``timeout_s`` (default ``connect_timeout_s``)."""
        if self._is_open:
            return
        deadline = time.monotonic() + self._check_timeout(timeout_s or self.config.connect_timeout_s)
        self._open(deadline)
        self._is_open = True
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="servo-cycle", daemon=True)
        self._thread.start()
        try:
            self._wait(lambda: all(self._feedback_seen), deadline, "first feedback (TPDO1) from every drive")
        except DriverError:
            self.close()
            raise
        self.log.info("servo link up", joints=self.joint_names)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        if self._is_open:
            self._is_open = False
            self._close()
        with self._lock:
            self._connected = [False] * len(self.joint_names)
            self._feedback_seen = [False] * len(self.joint_names)
            self._source = None

    def __enter__(self) -> "ServoLink":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ----------------------------------------------------------------- power
    def enable(self, joints: Iterable[str] | None = None, timeout_s: float = 2.0) -> None:
        """Bring ``joints`` (default all) to OPERATION_ENABLED in their configured
        mode (CSP, or IP with statusword bit 12 "ip mode active")."""
        indexes = self._joint_indexes(joints)
        deadline = time.monotonic() + self._check_timeout(timeout_s)
        with self._lock:
            self._require_connected(indexes)
            for j in indexes:
                self._raise_if_faulted(j)
            for j in indexes:
                if self._statusword[j] & cia402.STATUS_STO_ACTIVE:
                    raise DeviceFaultError(
                        f"joint {self.joint_names[j]}: safe torque off active (E-stop chain open); enable refused",
                        device=self.device,
                    )
            for j in indexes:
                self._desired[j] = PowerState.OPERATION_ENABLED
            self._stop_request = None
        self._wait(
            lambda: all(self._state(j) == PowerState.OPERATION_ENABLED and self._mode_ready(j) for j in indexes),
            deadline,
            "operation enabled",
            indexes,
            check_faults=True,
        )
        self.log.info("joints enabled", joints=[self.joint_names[j] for j in indexes])

    def disable(self, joints: Iterable[str] | None = None, timeout_s: float = 2.0) -> None:
        """Disable voltage (brakes engage); stops a running stream."""
        indexes = self._joint_indexes(joints)
        deadline = time.monotonic() + self._check_timeout(timeout_s)
        self.stop_stream()
        with self._lock:
            self._require_connected(indexes)
            for j in indexes:
                self._desired[j] = PowerState.SWITCH_ON_DISABLED
        self._wait(
            lambda: all(self._state(j) in (PowerState.SWITCH_ON_DISABLED, PowerState.FAULT) for j in indexes),
            deadline,
            "switch on disabled",
            indexes,
        )

    def request_quick_stop(self) -> None:
        """Quick stop every drive, without waiting: the RPDOs go out at once when
        the bus is free, and every cycle after until :meth:`enable`.  Check the
        outcome with :meth:`unconfirmed_stops`; never raises."""
        with self._lock:
            self._abort_stream(None)
            self._desired = [PowerState.QUICK_STOP_ACTIVE] * len(self.joint_names)
            if self._stop_request is None:
                self._stop_request = list(self._feedback_count)
            frames = self._frames()
        # Never wait long for the bus: if a bus swap holds it, the cycle thread
        # sends the quick stop as soon as the bus is back.
        sent = False
        if self._is_open and self._tx_lock.acquire(timeout=self.config.period_s):
            try:
                self._transmit(frames, sync=False)
                sent = True
            except DriverError as err:  # the cycle thread sends it again every period
                self.log.error("quick stop frames not sent", error=str(err))
            finally:
                self._tx_lock.release()
        self.log.warning("quick stop requested", sent_at_once=sent)

    def unconfirmed_stops(self) -> list[str]:
        """The joints whose statusword has not shown a stopped state since the
        quick stop was requested (every joint while no feedback comes); empty
        when every drive confirmed it.  CommandRefusedError if none was requested."""
        with self._lock:
            if self._stop_request is None:
                raise CommandRefusedError("no quick stop requested")
            return [self.joint_names[j] for j in range(len(self.joint_names)) if not self._stop_seen(j)]

    def stop_confirmed(self) -> bool:
        """True once every drive confirmed the requested quick stop."""
        return not self.unconfirmed_stops()

    def quick_stop(self, timeout_s: float | None = None) -> None:
        """Quick stop every drive and return once each confirmed it from its own
        statusword, within ``timeout_s`` (default ``quick_stop_confirm_s``).

        StopNotConfirmedError names the drives that did not, at once when the
        link is closed (nothing can be sent).  On the cycle thread (a stream
        source) the stop is requested and CommandRefusedError raised: the cycle
        that would bring the confirmation cannot run while it waits; call
        :meth:`request_quick_stop` there.
        """
        deadline_s = self._check_timeout(timeout_s or self.config.quick_stop_confirm_s)
        deadline = time.monotonic() + deadline_s
        self.request_quick_stop()
        if threading.current_thread() is self._thread:
            raise CommandRefusedError("quick_stop() cannot wait on the cycle thread; the stop is requested, "
                                      "use request_quick_stop() there", device=self.device)
        with self._changed:
            while True:
                missing = [self.joint_names[j] for j in range(len(self.joint_names)) if not self._stop_seen(j)]
                if not missing:
                    self.log.info("quick stop confirmed")
                    return
                left = deadline - time.monotonic()
                if left <= 0 or not self._is_open:
                    error = StopNotConfirmedError(missing, deadline_s, device=self.device)
                    self.log.error("quick stop not confirmed", joints=missing,
                                   link="open" if self._is_open else "closed")
                    raise error
                self._changed.wait(min(left, 0.02))

    def fault_reset(self, joints: Iterable[str] | None = None, timeout_s: float = 1.0) -> None:
        """Rising edge of controlword bit 7; the drives go to switch on disabled."""
        indexes = self._joint_indexes(joints)
        deadline = time.monotonic() + self._check_timeout(timeout_s)
        with self._lock:
            self._require_connected(indexes)
            for j in indexes:
                self._desired[j] = PowerState.SWITCH_ON_DISABLED
                if self._state(j) in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
                    self._fault_reset_cycles[j] = 3  # 0 -> 0x80 edge, held a few cycles
        self._wait(
            lambda: all(self._state(j) not in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE) for j in indexes),
            deadline,
            "fault reset",
            indexes,
        )

    # ------------------------------------------------------------ feedback
    def states(self) -> dict[str, JointState]:
        with self._lock:
            return {
                name: JointState(
                    name=name,
                    node=self.config.joints[j].node,
                    power_state=self._state(j),
                    fault_code=self._error_code[j],
                    brake_engaged=self._brake[j],
                    homed=bool(self._statusword[j] & cia402.STATUS_POSITION_VALID),
                    sto_active=bool(self._statusword[j] & cia402.STATUS_STO_ACTIVE),
                    connected=self._connected[j] and self._feedback_seen[j],
                    mode=self._mode_display[j],
                )
                for j, name in enumerate(self.joint_names)
            }

    def positions_rad(self) -> np.ndarray:
        with self._lock:
            self._require_connected(range(len(self.joint_names)))
            return np.array(self._position_counts, dtype=float) / self._counts_per_rad

    def velocities_rad_s(self) -> np.ndarray:
        with self._lock:
            self._require_connected(range(len(self.joint_names)))
            return np.array(self._velocity_counts, dtype=float) / self._counts_per_rad

    def setpoints_rad(self) -> np.ndarray:
        """The targets sent in the last cycle (rad)."""
        with self._lock:
            return np.array(self._setpoint_counts, dtype=float) / self._counts_per_rad

    # ------------------------------------------------------- helpers (locked)
    def _state(self, j: int) -> PowerState:
        return cia402.decode_state(self._statusword[j])

    def _stop_seen(self, j: int) -> bool:
        """Joint ``j`` reported a stopped state in a TPDO1 received after the quick stop request."""
        request = self._stop_request
        return (
            request is not None
            and self._connected[j] and self._feedback_seen[j]
            and self._feedback_count[j] > request[j]
            and self._state(j) in cia402.STOPPED_STATES
        )

    def _frames(self) -> list[tuple[int, int, int]]:
        frames = []
        for j in range(len(self.joint_names)):
            if self._fault_reset_cycles[j] > 0:
                self._fault_reset_cycles[j] -= 1
                controlword = cia402.CONTROLWORD_FAULT_RESET
            else:
                controlword = cia402.step_toward(self._state(j), self._desired[j])
                if self._homing_start[j] and controlword == cia402.CONTROLWORD_ENABLE_OPERATION:
                    controlword |= cia402.CONTROLWORD_HOMING_START
                elif self._state(j) == PowerState.OPERATION_ENABLED and self._mode_display[j] == self._mode[j]:
                    controlword = cia402.operation_controlword(controlword, self._mode[j])
            frames.append((controlword, self._setpoint_counts[j], self._mode[j]))
        return frames

    def _health_error(self) -> DriverError | None:
        """Backend hook: a link-wide problem (bus down, garbage) or None."""
        return None

    def _require_link(self) -> None:
        if not self._is_open:
            raise NotConnectedError("servo link is not connected; call connect()", device=self.device)
        error = self._health_error()
        if error is not None:
            raise error

    def _require_connected(self, indexes: Iterable[int]) -> None:
        self._require_link()
        down = [self.joint_names[j] for j in indexes if not (self._connected[j] and self._feedback_seen[j])]
        if down:
            raise NotConnectedError(f"no heartbeat/feedback from joint(s) {', '.join(down)}", device=self.device)

    def _raise_if_faulted(self, j: int) -> None:
        if self._state(j) in (PowerState.FAULT, PowerState.FAULT_REACTION_ACTIVE):
            code = self._error_code[j]
            raise DeviceFaultError(
                f"joint {self.joint_names[j]} (node {self.config.joints[j].node}) in fault: "
                f"0x603F = 0x{code:04X} ({cia402.ERROR_MESSAGES.get(code, 'unknown')}); call fault_reset()",
                device=self.device,
            )

    def _joint_indexes(self, joints: Iterable[str] | None) -> list[int]:
        if joints is None:
            return list(range(len(self.joint_names)))
        if isinstance(joints, str):
            joints = [joints]
        indexes = []
        for name in joints:
            if name not in self.joint_names:
                raise ValueError(f"unknown joint {name!r}; joints are {', '.join(self.joint_names)}")
            indexes.append(self.joint_names.index(name))
        return indexes

    @staticmethod
    def _check_timeout(timeout_s: float) -> float:
        if not (isinstance(timeout_s, (int, float)) and math.isfinite(timeout_s) and timeout_s > 0):
            raise ValueError(f"timeout_s must be a positive number of seconds, got {timeout_s!r}")
        return float(timeout_s)

    @staticmethod
    def _remaining(deadline: float) -> float:
        return max(0.01, deadline - time.monotonic())

    def _wait(self, predicate, deadline: float, what: str, indexes=(), check_faults: bool = False,
              require_enabled: bool = False) -> None:
        with self._changed:
            while True:
                if check_faults:
                    self._require_connected(indexes)
                    for j in indexes:
                        self._raise_if_faulted(j)
                if require_enabled:
                    # A quick stop, STO or disable ends a drive-side motion: fail now, not at the deadline.
                    for j in indexes:
                        if self._state(j) != PowerState.OPERATION_ENABLED:
                            raise DeviceFaultError(
                                f"joint {self.joint_names[j]} left operation enabled while waiting for {what} "
                                f"(now {self._state(j).name})",
                                device=self.device,
                            )
                if predicate():
                    return
                left = deadline - time.monotonic()
                if left <= 0:
                    detail = ", ".join(f"{self.joint_names[j]}={self._state(j).name}" for j in indexes)
                    raise DriverTimeoutError(
                        f"timed out waiting for {what}" + (f" ({detail})" if detail else ""), device=self.device
                    )
                if not self._is_open:
                    raise NotConnectedError(f"link closed while waiting for {what}", device=self.device)
                self._changed.wait(min(left, 0.05))
