"""The conveyor as the supervisor sees it: :class:`ConveyorDriver`.

The base class owns every rule that does not depend on the fieldbus: unit and
range checks, timeouts (a call never blocks beyond its ``timeout_s``), edge
detection of photo-eyes, the stopping point of an index move, logging, and
the **keep-alive** of the drive's communication-loss watchdog: with
``config.comm_timeout_s`` set, every run command (``start``/``index``) first
writes it to the drive (holding register ``comm_timeout``), and while the belt
is commanded to run the backend's keep-alive (for Modbus the one of
:meth:`drivers.modbus_transport.ModbusTransport.start_keepalive`) reads the
status whenever the link has been quiet for ``keepalive_period_s``.  So the
drive stops the belt (fault 0x7520) only when this process or the link is
really gone: killed, closed without ``stop()``, or a link that stays down.
``stop()`` ends the keep-alive's requests *before* it writes, so a stop that
fails on the link is backed by the drive's watchdog.

Life cycle: the constructor opens nothing and starts no thread;
:meth:`connect` opens the link and proves the drive answers (a status read);
a request before it opens the link too, and after a loss the next request
reopens it.  :meth:`close` ends the keep-alive and the link; the driver is a
context manager (``with driver:`` = connect … close).

**Edges the host did not see.**  A poll loop misses a short blocked beam when
the host stalls (an item passing the eye between two polls), and an item is
carried on while the stop command is on its way.  Where the drive has them
(``register_map.edge_counts``, ``register_map.stop_at_eye``), rising edges
are read from the drive's own edge counters, and :meth:`run_to_photo_eye`
arms the drive to stop the belt itself on the edge; without them the driver
polls the beam's level as before.

A backend fills eight small hooks (``_read_status``, ``_read_photo_eyes``,
``_read_edge_counts``, ``_write_control``, ``_write_speed``,
``_write_acceleration``, ``_write_comm_timeout``, ``_write_stop_at_eye``),
``_start_keepalive`` and ``_close_link``.

Units are in the names: mm, mm/s, mm/s², seconds.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from typing import Literal

from drivers.errors import DeviceFaultError, DriverTimeoutError, InvalidArgumentError, MotionAbortedError
from drivers.logs import get_logger
from drivers.conveyor.codec import (
    ConveyorFault,
    ConveyorStatus,
    comm_timeout_to_counts,
    counts_delta,
    edges_since,
    fault_from_code,
    stop_at_eye_value,
)
from drivers.conveyor.config import ConveyorConfig

Edge = Literal["rising", "falling"]

# Modbus exception codes that mean "this drive has no such register (or value)",
# as against 4 (device failure) or 6 (busy): only these get "set ... null" advice.
ILLEGAL_DATA_ADDRESS = 2
ILLEGAL_ADDRESS_OR_VALUE = (2, 3)


class ConveyorDriver(ABC):
    """Start, stop, set speed, index by a distance, wait for photo-eyes, faults."""

    def __init__(self, config: ConveyorConfig, *, name: str = "conveyor") -> None:
        self.config = config
        self.name = name
        self.photo_eye_names: tuple[str, ...] = tuple(config.register_map.photo_eyes)
        self._speed_mm_s = 0.0
        self._log = get_logger(__name__, device=name)
        self._belt_commanded = False  # a run command was sent and no stop since: keep the drive's watchdog fed
        self._closed = False

    # ---- hooks a backend fills ---------------------------------------------
    @abstractmethod
    def _read_status(self, deadline: float | None) -> ConveyorStatus: ...

    @abstractmethod
    def _read_photo_eyes(self, deadline: float | None) -> dict[str, bool]: ...

    @abstractmethod
    def _read_edge_counts(self, deadline: float | None) -> dict[str, int]:
        """Every photo-eye's rising-edge counter (only called when ``register_map.edge_counts`` is set)."""

    @abstractmethod
    def _write_stop_at_eye(self, value: int, deadline: float | None) -> None:
        """Holding register stop_at_eye (0 = off; only called when ``register_map.stop_at_eye`` is set)."""

    @abstractmethod
    def _write_control(self, *, run: bool, reverse: bool, fault_reset: bool, deadline: float | None) -> None: ...

    @abstractmethod
    def _write_speed(self, speed_mm_s: int, deadline: float | None) -> None: ...

    @abstractmethod
    def _write_acceleration(self, acceleration_mm_s2: int, deadline: float | None) -> None: ...

    @abstractmethod
    def _write_comm_timeout(self, counts: int, deadline: float | None) -> None:
        """Holding register comm_timeout (10 ms per count, 0 = off)."""

    @abstractmethod
    def _start_keepalive(self) -> None:
        """Start reading the status (``_read_status``) whenever the link has been
        quiet for ``keepalive_period_s`` while :attr:`belt_commanded`; idempotent."""

    @abstractmethod
    def _close_link(self) -> None:
        """End the keep-alive and close the link."""

    # ---- life cycle ---------------------------------------------------------------
    @property
    def belt_commanded(self) -> bool:
        """A run command was sent and no stop since: the keep-alive feeds the drive's watchdog."""
        return self._belt_commanded and not self._closed

    def connect(self) -> None:
        """Open the link and prove the drive answers (one status read)."""
        self._read_status(self._call_deadline())

    def close(self) -> None:
        """Stop the keep-alive and close the link (a belt left running is then
        stopped by the drive's watchdog after comm_timeout_s)."""
        self._closed = True
        self._belt_commanded = False
        self._close_link()

    def _comm_timeout_counts(self) -> int:
        return comm_timeout_to_counts(self.config.comm_timeout_s)

    def _arm_watchdog(self, deadline: float | None) -> None:
        """Write comm_timeout (part of every run command) and start the keep-alive."""
        if self.config.comm_timeout_s is None:
            return
        try:
            self._write_comm_timeout(self._comm_timeout_counts(), deadline)
        except DeviceFaultError as err:
            if getattr(err, "exception_code", None) not in ILLEGAL_ADDRESS_OR_VALUE:
                raise  # a device failure or a busy drive, not a missing register
            raise DeviceFaultError(
                f"{err}; the drive refuses comm_timeout_s={self.config.comm_timeout_s:g} at register_map.comm_timeout="
                f"{self.config.register_map.comm_timeout} (set comm_timeout_s: null if it has no communication watchdog)",
                device=self.name,
            ) from err
        if not self._closed:
            self._start_keepalive()

    def _run_command(self, *, reverse: bool, deadline: float | None, stop_at_eye: int | None = None) -> None:
        """The run bit, with the watchdog armed; a failed write ends the keep-alive
        (a run command that did arrive is then ended by the drive's watchdog).

        ``stop_at_eye``: the discrete-input address of the photo-eye whose rising
        edge the drive stops at; every other run clears it (a stop armed by an
        earlier, interrupted run must not cut an index move short)."""
        self._arm_watchdog(deadline)
        address = self.config.register_map.stop_at_eye
        if address is not None:
            try:
                self._write_stop_at_eye(stop_at_eye_value(stop_at_eye), deadline)
            except DeviceFaultError as err:
                if getattr(err, "exception_code", None) not in ILLEGAL_ADDRESS_OR_VALUE:
                    raise
                raise DeviceFaultError(
                    f"{err}; the drive refuses register_map.stop_at_eye={address} (set stop_at_eye: null "
                    "if it cannot stop on a photo-eye input itself)", device=self.name,
                ) from err
        self._belt_commanded = True
        try:
            self._write_control(run=True, reverse=reverse, fault_reset=False, deadline=deadline)
        except BaseException:
            self._belt_commanded = False
            raise

    def __enter__(self) -> "ConveyorDriver":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---- checks ----------------------------------------------------------------
    def _check_speed(self, speed_mm_s: float) -> int:
        limit = self.config.max_speed_mm_s
        if not (isinstance(speed_mm_s, (int, float)) and math.isfinite(speed_mm_s)):
            raise InvalidArgumentError(f"{self.name}: speed_mm_s must be a finite number, got {speed_mm_s!r}")
        if not 0 <= speed_mm_s <= limit:
            raise InvalidArgumentError(f"{self.name}: speed_mm_s={speed_mm_s:g} outside 0..{limit:g} mm/s")
        return round(speed_mm_s)

    @staticmethod
    def _check_timeout(timeout_s: float) -> float:
        if not (isinstance(timeout_s, (int, float)) and timeout_s > 0 and math.isfinite(timeout_s)):
            raise InvalidArgumentError(f"timeout_s must be a positive number of seconds, got {timeout_s!r}")
        return float(timeout_s)

    def _ready_to_run(self, deadline: float | None) -> ConveyorStatus:
        status = self._read_status(deadline)
        if status.fault:
            raise DeviceFaultError(f"drive reports {fault_from_code(status.fault_code)}; call reset_fault()", device=self.name)
        if not status.remote_enabled:
            raise DeviceFaultError("drive is not in remote mode (status bit remote_enabled is 0)", device=self.name)
        return status

    # ---- the interface ---------------------------------------------------------
    def status(self) -> ConveyorStatus:
        """Status word, actual speed (mm/s, signed), position (mm), fault code."""
        return self._read_status(None)

    def photo_eyes(self) -> dict[str, bool]:
        """Every photo-eye by name: True while a beam is blocked."""
        return self._read_photo_eyes(None)

    def faults(self) -> tuple[ConveyorFault, ...]:
        """The active drive fault (empty when the fault bit is clear)."""
        status = self._read_status(None)
        return (fault_from_code(status.fault_code),) if status.fault else ()

    def reset_fault(self, timeout_s: float = 1.0) -> None:
        """Pulse the fault-reset bit; DeviceFaultError if the fault persists."""
        deadline = time.monotonic() + self._check_timeout(timeout_s)
        self._write_control(run=False, reverse=False, fault_reset=True, deadline=deadline)
        self._write_control(run=False, reverse=False, fault_reset=False, deadline=deadline)
        status = None
        while True:
            late = f"{fault_from_code(status.fault_code) if status else 'fault'} persists after fault reset"
            try:
                status = self._polled(self._read_status, deadline, late)
            except DriverTimeoutError as err:
                if str(err).endswith(late):
                    raise DeviceFaultError(late, device=self.name) from err
                raise
            if not status.fault:
                self._log.info("conveyor_fault_reset")
                return
            if time.monotonic() + self.config.poll_period_s > deadline:
                raise DeviceFaultError(f"{fault_from_code(status.fault_code)} persists after fault reset", device=self.name)
            time.sleep(self.config.poll_period_s)

    def _call_deadline(self) -> float:
        """One request's bound, used as the deadline of a whole call without its own timeout_s."""
        return time.monotonic() + self.config.timeout_s * (self.config.retries + 1)

    def set_speed(self, speed_mm_s: float, *, _deadline: float | None = None) -> None:
        """Speed setpoint in mm/s (0..max_speed_mm_s); takes effect at once if running."""
        value = self._check_speed(speed_mm_s)
        self._write_speed(value, _deadline)
        self._speed_mm_s = float(value)
        self._log.info("conveyor_speed", speed_mm_s=value)

    def start(self, speed_mm_s: float | None = None, *, reverse: bool = False) -> None:
        """Run the belt (forward = items towards the pick station).

        Its requests share one deadline: timeout_s × (retries + 1) for the whole call.
        """
        deadline = self._call_deadline()
        if speed_mm_s is not None:
            self.set_speed(speed_mm_s, _deadline=deadline)
        self._ready_to_run(deadline)
        self._write_acceleration(round(self.config.acceleration_mm_s2), deadline)
        self._run_command(reverse=reverse, deadline=deadline)
        self._log.info("conveyor_start", reverse=reverse, speed_mm_s=self._speed_mm_s)

    def stop(self) -> None:
        """Ramp down with the configured deceleration (clears the run bit).

        The keep-alive ends first: if this write fails, the drive's watchdog stops the belt."""
        self._belt_commanded = False
        self._write_control(run=False, reverse=False, fault_reset=False, deadline=None)
        self._log.info("conveyor_stop")

    def wait_stopped(self, timeout_s: float = 5.0) -> ConveyorStatus:
        """Wait until the drive reports not running and zero speed."""
        deadline = time.monotonic() + self._check_timeout(timeout_s)
        message = f"belt still moving after {timeout_s:g} s"
        while True:
            status = self._polled(self._read_status, deadline, message)
            if not status.running and status.speed_mm_s == 0:
                return status
            self._sleep_until_next_poll(deadline, f"belt still moving at {status.speed_mm_s:g} mm/s after {timeout_s:g} s")

    def _polled(self, read, deadline: float, message: str):
        """``read(deadline)``; a timeout caused by the caller's deadline gets ``message``."""
        try:
            return read(deadline)
        except DriverTimeoutError as err:
            if time.monotonic() >= deadline - 0.002:
                raise DriverTimeoutError(message, device=self.name) from err
            raise

    def _sleep_until_next_poll(self, deadline: float, message: str) -> None:
        if time.monotonic() + self.config.poll_period_s > deadline:
            raise DriverTimeoutError(message, device=self.name)
        time.sleep(self.config.poll_period_s)

    def index(self, distance_mm: float, speed_mm_s: float, timeout_s: float) -> float:
        """Move the belt by ``distance_mm`` (negative = reverse) and stop.

        The run bit is cleared when the remaining distance equals the braking
        distance v²/(2a) at the configured acceleration; returns the distance
        actually travelled (mm, from the encoder).  On timeout the belt is
        stopped and DriverTimeoutError raised; a :meth:`stop` from another
        thread ends the wait at once with MotionAbortedError.
        """
        if not (isinstance(distance_mm, (int, float)) and math.isfinite(distance_mm)) or distance_mm == 0:
            raise InvalidArgumentError(f"{self.name}: distance_mm must be a non-zero finite number, got {distance_mm!r}")
        if self._check_speed(speed_mm_s) <= 0:
            raise InvalidArgumentError(f"{self.name}: speed_mm_s must be > 0 for an index move, got {speed_mm_s!r}")
        timeout_s = self._check_timeout(timeout_s)
        deadline = time.monotonic() + timeout_s
        reverse = distance_mm < 0
        target = abs(distance_mm)
        acceleration = self.config.acceleration_mm_s2
        self.set_speed(speed_mm_s, _deadline=deadline)
        start = self._ready_to_run(deadline)
        self._write_acceleration(round(acceleration), deadline)
        self._run_command(reverse=reverse, deadline=deadline)
        self._log.info("conveyor_index", distance_mm=distance_mm, speed_mm_s=speed_mm_s)
        late = f"index of {distance_mm:g} mm not done after {timeout_s:g} s"
        previous = 0.0
        try:
            while True:
                status = self._polled(self._read_status, deadline, late)
                if status.fault:
                    raise DeviceFaultError(f"index interrupted by drive {fault_from_code(status.fault_code)}", device=self.name)
                travelled = abs(self._travel_mm(start, status))
                if not self._belt_commanded:
                    # stop() from another thread (an interlock's Abort, an operator's
                    # Stop): the index will not finish; say so now, not at timeout_s.
                    raise MotionAbortedError(f"{self.name}: index of {distance_mm:g} mm interrupted by a stop command "
                                      f"(travelled {travelled:.1f} mm)")
                speed = abs(status.speed_mm_s)
                braking = speed * speed / (2 * acceleration)
                # The next poll comes one loop later: assume the belt travels as far as
                # during the last loop (measured, so it includes the link latency and
                # any scheduling delay), at least one poll period at the current speed.
                lookahead = max(travelled - previous, speed * self.config.poll_period_s)
                previous = travelled
                if travelled + braking + lookahead >= target:
                    break
                self._sleep_until_next_poll(deadline, f"{late} (travelled {travelled:.1f} mm)")
            self._belt_commanded = False
            self._write_control(run=False, reverse=False, fault_reset=False, deadline=deadline)
            remaining = max(0.0, deadline - time.monotonic())
            if remaining <= 0:
                raise DriverTimeoutError(f"{late} (belt commanded to stop)", device=self.name)
            final = self.wait_stopped(remaining)
        except BaseException:
            # Never leave the belt running after a failed index: best effort, own short
            # timeout; the keep-alive ends, so the drive's watchdog backs a failed stop.
            self._belt_commanded = False
            try:
                self._write_control(run=False, reverse=False, fault_reset=False, deadline=time.monotonic() + self.config.timeout_s)
            except Exception as stop_error:  # the drive's watchdog is left to stop the belt: say so
                self._log.error("conveyor_stop_after_error_failed", error=str(stop_error))
            raise
        moved = self._travel_mm(start, final)
        self._log.info("conveyor_indexed", requested_mm=distance_mm, moved_mm=round(moved, 1))
        return moved

    def _travel_mm(self, start: ConveyorStatus, now: ConveyorStatus) -> float:
        return counts_delta(start.position_counts, now.position_counts) * self.config.register_map.position_mm_per_count

    def _check_eye(self, name: str) -> None:
        if name not in self.photo_eye_names:
            raise InvalidArgumentError(f"{self.name}: unknown photo-eye {name!r}; known: {', '.join(self.photo_eye_names)}")

    def _counts_edges(self) -> bool:
        return self.config.register_map.edge_counts is not None

    def _edge_counts(self, deadline: float | None) -> dict[str, int]:
        try:
            return self._read_edge_counts(deadline)
        except DeviceFaultError as err:
            if getattr(err, "exception_code", None) != ILLEGAL_DATA_ADDRESS:
                raise
            raise DeviceFaultError(
                f"{err}; the drive refuses register_map.edge_counts={self.config.register_map.edge_counts} "
                "(set edge_counts: null if it does not count photo-eye edges)", device=self.name,
            ) from err

    def wait_photo_eye(self, name: str, edge: Edge = "rising", timeout_s: float = 10.0) -> ConveyorStatus:
        """Wait for an edge of photo-eye ``name`` (rising = beam becomes blocked).

        An edge needs the opposite level first: if the beam is already blocked,
        a rising edge is the next one after it clears.  A rising edge is read
        from the drive's edge counter where it has one (so an item that passed
        the beam between two polls is not missed), else from the beam's level.
        Returns the drive status read right after the edge (its ``position_mm``
        locates the item).
        """
        self._check_eye(name)
        if edge not in ("rising", "falling"):
            raise InvalidArgumentError(f"{self.name}: edge must be 'rising' or 'falling', got {edge!r}")
        timeout_s = self._check_timeout(timeout_s)
        deadline = time.monotonic() + timeout_s
        late = f"no {edge} edge of photo-eye {name!r} within {timeout_s:g} s"
        if edge == "rising" and self._counts_edges():
            baseline = self._polled(self._edge_counts, deadline, late)[name]
            return self._wait_counted_edge(name, baseline, deadline, late)
        previous = self._polled(self._read_photo_eyes, deadline, late)[name]
        return self._wait_level_edge(name, edge, previous, deadline, late)

    def _wait_counted_edge(self, name: str, baseline: int, deadline: float, late: str) -> ConveyorStatus:
        while True:
            self._sleep_until_next_poll(deadline, late)
            edges = edges_since(baseline, self._polled(self._edge_counts, deadline, late)[name])
            if edges:
                if edges > 1:  # more than one item passed since the wait began: the cycle sees only the first
                    self._log.warning("photo_eye_several_edges", eye=name, edges=edges)
                self._log.info("photo_eye_edge", eye=name, edge="rising", counted=True)
                # Own short deadline: the edge is already seen, only its position is read.
                return self._read_status(time.monotonic() + self.config.timeout_s)

    def _wait_level_edge(self, name: str, edge: Edge, previous: bool, deadline: float, late: str) -> ConveyorStatus:
        wanted = edge == "rising"
        while True:
            self._sleep_until_next_poll(deadline, late)
            level = self._polled(self._read_photo_eyes, deadline, late)[name]
            if level == wanted and previous != wanted:
                self._log.info("photo_eye_edge", eye=name, edge=edge)
                return self._read_status(time.monotonic() + self.config.timeout_s)
            previous = level

    def run_to_photo_eye(self, name: str, speed_mm_s: float, timeout_s: float = 10.0) -> ConveyorStatus:
        """Run the belt forward until the next rising edge of photo-eye ``name``, and stop.

        Where the drive has ``stop_at_eye`` it stops the belt on the edge itself,
        so the item stands within the braking distance v²/(2a) past the beam
        however late the host polls; the driver clears the run bit as well.  The
        baseline of the edge counter is read before the run, so an edge that
        comes before the first poll counts.  Returns the status read right after
        the edge; on a timeout (no item came) or any error the belt is stopped
        and the error raised.
        """
        self._check_eye(name)
        if self._check_speed(speed_mm_s) <= 0:
            raise InvalidArgumentError(f"{self.name}: speed_mm_s must be > 0 to run to a photo-eye, got {speed_mm_s!r}")
        timeout_s = self._check_timeout(timeout_s)
        deadline = time.monotonic() + timeout_s
        late = f"no item at photo-eye {name!r} within {timeout_s:g} s"
        counted = self._counts_edges()
        if counted:
            baseline = self._polled(self._edge_counts, deadline, late)[name]
        else:
            previous = self._polled(self._read_photo_eyes, deadline, late)[name]
        self.set_speed(speed_mm_s, _deadline=deadline)
        self._ready_to_run(deadline)
        self._write_acceleration(round(self.config.acceleration_mm_s2), deadline)
        self._run_command(reverse=False, deadline=deadline, stop_at_eye=self.config.register_map.photo_eyes[name])
        self._log.info("conveyor_run_to_photo_eye", eye=name, speed_mm_s=speed_mm_s)
        try:
            if counted:
                status = self._wait_counted_edge(name, baseline, deadline, late)
            else:
                status = self._wait_level_edge(name, "rising", previous, deadline, late)
            self._belt_commanded = False
            self._write_control(run=False, reverse=False, fault_reset=False,
                                deadline=time.monotonic() + self.config.timeout_s * (self.config.retries + 1))
        except BaseException:
            # As index(): never leave the belt running; the drive's watchdog backs a failed stop.
            # Then disarm the stop at the eye (every later run clears it as well).
            self._belt_commanded = False
            try:
                self._write_control(run=False, reverse=False, fault_reset=False, deadline=time.monotonic() + self.config.timeout_s)
                if self.config.register_map.stop_at_eye is not None:
                    self._write_stop_at_eye(0, time.monotonic() + self.config.timeout_s)
            except Exception as stop_error:  # the drive's watchdog is left to stop the belt: say so
                self._log.error("conveyor_stop_after_error_failed", error=str(stop_error))
            raise
        return status
