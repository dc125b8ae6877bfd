"""The servo link's cycle thread and its setpoint stream.

Once per period the cycle thread asks the stream source for the next
setpoints, checks them, and sends one RPDO1 per drive (controlword, target,
mode) and one SYNC; a standing quick stop goes out again in every cycle
until the drives confirm it (:meth:`drivers.servo.link.ServoLink.quick_stop`).

Stream contract
    ``source(cycle_index, t_s)`` is called once per servo period from the
    link's own cycle thread; ``cycle_index`` counts from 0 at
    :meth:`start_stream`, ``t_s`` is the link clock's time since
    :meth:`start_stream` (plant seconds in simulation; sample trajectories at
    ``t_s``, not at ``cycle_index * period_s``, see "clock" below).  It returns
    7 target angles in radians (S1..W2), or ``None`` to hold the last
    setpoint, or raises ``StopIteration`` to end the stream (the link holds).
    It must return within a fraction of the period and must not call the
    link's blocking methods.  Every setpoint is checked: finite, inside
    ``[min_rad, max_rad]`` (else :class:`SetpointRangeError`) and not faster
    than ``max_velocity_rad_s`` (else :class:`MotionAbortedError`).  A failed check,
    an exception from the source, or a joint leaving OPERATION_ENABLED stops
    the stream; the link holds position and :attr:`stream_error` says why.
    A stream needs every joint enabled in its configured mode
    (``DriveJointConfig.operation_mode``) and not homing: CSP (0x6060 = 8,
    the set-point goes to 0x607A), or IP (0x6060 = 7, the set-point goes to
    the data record 0x60C1:01 and the drive reports statusword bit 12 "ip
    mode active"); the stream is the same for the caller either way.

Clock and K
    ``period_s`` is in the clock's seconds.  The clock is the ``clock``
    argument (anything with ``now()`` and ``speed``, e.g. the plant's
    SimClock in-process) or real time × ``config.clock_speed`` (set it to K
    when the simulated cell runs in another process at K× speed).  With the
    clock running K times faster than real time, the cycle thread runs every
    ``max(period_s / K, min_real_period_s)`` real seconds; when the floor
    wins, one cycle spans more than ``period_s`` plant seconds and ``t_s``
    tells the source how much.  Timeouts (``timeout_s``) are real seconds.
"""

from __future__ import annotations

import time
from typing import Callable

import numpy as np

from drivers.errors import CommandRefusedError, DeviceFaultError, DriverError, MotionAbortedError, SetpointRangeError
from drivers.servo import cia402
from drivers.servo.cia402 import PowerState

SetpointSource = Callable[[int, float], "np.ndarray | None"]


class SetpointCycle:
    """The cycle thread and the stream of :class:`~drivers.servo.link.ServoLink`
    (a part of it: the state it uses is the link's, see ``ServoLink.__init__``)."""

    # ---------------------------------------------------------------- stream
    def start_stream(self, source: SetpointSource) -> None:
        if not callable(source):
            raise TypeError("source must be callable as source(cycle_index, t_s)")
        with self._lock:
            all_joints = range(len(self.joint_names))
            self._require_connected(all_joints)
            not_ready = [
                f"{self.joint_names[j]} ({self.config.joints[j].operation_mode.upper()})"
                for j in all_joints
                if not self._follows_stream(j)
            ]
            if not_ready:
                raise CommandRefusedError(f"cannot stream: joints not enabled in their configured mode: "
                                          f"{', '.join(not_ready)}")
            if self._source is not None:
                raise CommandRefusedError("a stream is already running; stop_stream() first")
            self._setpoint_rad = np.array(self._setpoint_counts, dtype=float) / self._counts_per_rad
            self._stream_cycle = 0
            self._stream_t0 = self.clock.now()
            self._stream_last_t = 0.0
            self.stream_error = None
            self._stream_done.clear()
            self._source = source

    def stop_stream(self) -> None:
        with self._lock:
            self._source = None
            self._stream_done.set()

    @property
    def stream_running(self) -> bool:
        return self._source is not None

    def wait_stream(self, timeout_s: float) -> bool:
        """Wait until the stream ends; True if it ended, False on timeout."""
        return self._stream_done.wait(self._check_timeout(timeout_s))

    def _abort_stream(self, error: Exception | None) -> None:
        with self._lock:
            if self._source is not None:
                self._source = None
                self.stream_error = error
                if error is not None:
                    self.log.error("stream stopped", error=str(error))
                self._stream_done.set()


    def _follows_stream(self, j: int) -> bool:
        """Joint ``j`` takes the stream's set-points now: enabled, in its
        configured mode, not homing, and in IP mode with bit 12 "ip mode active"."""
        mode = self._operating_mode[j]
        return (
            self._state(j) == PowerState.OPERATION_ENABLED
            and self._mode_display[j] == mode
            and self._mode[j] == mode
            and not self._homing_start[j]
            and (mode != cia402.MODE_IP or cia402.ip_mode_active(self._statusword[j]))
        )

    def _mode_ready(self, j: int) -> bool:
        """The commanded mode is in effect as far as enable() waits for it:
        in IP mode the drive reports "ip mode active" (statusword bit 12);
        CSP and homing need nothing beyond operation enabled."""
        if self._mode[j] != cia402.MODE_IP:
            return True
        return self._mode_display[j] == cia402.MODE_IP and cia402.ip_mode_active(self._statusword[j])

    # ----------------------------------------------------------- cycle thread
    def _real_period_s(self) -> float:
        speed = float(getattr(self.clock, "speed", 1.0) or 1.0)
        return max(self.config.period_s / speed, self.config.min_real_period_s)

    def _run(self) -> None:
        next_due = time.monotonic()
        while not self._stop.is_set():
            period = self._real_period_s()
            next_due += period
            delay = next_due - time.monotonic()
            if delay > 0:
                self._stop.wait(delay)
            elif delay < -period:
                self.overruns += 1
                next_due = time.monotonic()  # skip the missed cycles instead of bursting
            try:
                self._cycle()
            except DriverError as err:
                self.log.warning("servo cycle failed", error=str(err))
            except Exception as err:  # never let the cycle thread die silently
                self.log.error("servo cycle crashed", error=repr(err))
                self._abort_stream(DriverError(f"cycle thread error: {err!r}", device=self.device))
            with self._changed:
                self._changed.notify_all()

    def _cycle(self) -> None:
        source = self._source
        if source is not None:
            self._step_stream(source)
        with self._lock:
            # Joints that do not follow set-points (disabled, homing, IP not yet
            # active) track their actual position, so enabling or switching back
            # to the configured mode never makes a jump.
            for j in range(len(self.joint_names)):
                if not self._follows_stream(j):
                    self._setpoint_counts[j] = self._position_counts[j]
            frames = self._frames()
        self.cycles += 1
        with self._tx_lock:
            self._transmit(frames, sync=True)
        self._service(time.monotonic())

    def _step_stream(self, source: SetpointSource) -> None:
        with self._lock:
            lost = [
                self.joint_names[j]
                for j in range(len(self.joint_names))
                if self._state(j) != PowerState.OPERATION_ENABLED or not self._connected[j]
            ]
            if lost:
                faulted = [j for j in range(len(self.joint_names)) if self._state(j) == PowerState.FAULT]
                if faulted:
                    j = faulted[0]
                    error: DriverError = DeviceFaultError(
                        f"joint {self.joint_names[j]} faulted during stream: 0x603F = 0x{self._error_code[j]:04X} "
                        f"({cia402.ERROR_MESSAGES.get(self._error_code[j], 'unknown')})",
                        device=self.device,
                    )
                else:
                    error = DeviceFaultError(f"joints left operation enabled during stream: {', '.join(lost)}",
                                             device=self.device)
                self._abort_stream(error)
                return
            inactive = [
                self.joint_names[j]
                for j in range(len(self.joint_names))
                if self._operating_mode[j] == cia402.MODE_IP and not self._follows_stream(j)
            ]
            if inactive:
                self._abort_stream(DeviceFaultError(
                    f"IP mode no longer active (statusword bit 12) during stream: {', '.join(inactive)}",
                    device=self.device))
                return
            cycle = self._stream_cycle
            t_s = self.clock.now() - self._stream_t0
        try:
            value = source(cycle, t_s)
        except StopIteration:
            self._abort_stream(None)
            return
        except Exception as err:
            self._abort_stream(MotionAbortedError(f"stream source raised {err!r} at cycle {cycle}"))
            return
        with self._lock:
            if self._source is not source:
                return
            self._stream_cycle = cycle + 1
            dt = max(t_s - self._stream_last_t, self.config.period_s)
            self._stream_last_t = t_s
            if value is None:
                return
            try:
                target = self._check_setpoint(value, dt)
            except MotionAbortedError as err:
                self._abort_stream(err)
                return
            self._setpoint_rad = target
            for j in range(len(self.joint_names)):
                self._setpoint_counts[j] = int(round(target[j] * self._counts_per_rad[j]))

    def _check_setpoint(self, value, dt_s: float) -> np.ndarray:
        try:
            target = np.asarray(value, dtype=float).reshape(-1)
        except (TypeError, ValueError) as err:
            raise MotionAbortedError(f"stream setpoint is not a numeric array: {err}") from err
        if target.shape != (len(self.joint_names),):
            raise MotionAbortedError(f"stream setpoint needs {len(self.joint_names)} joint angles, got shape {target.shape}")
        if not np.all(np.isfinite(target)):
            raise MotionAbortedError("stream setpoint has a non-finite value")
        outside = (target < self._min_rad) | (target > self._max_rad)
        if outside.any():
            j = int(np.argmax(outside))
            raise SetpointRangeError(
                f"stream setpoint for {self.joint_names[j]} = {target[j]:.4f} rad is outside "
                f"[{self._min_rad[j]:.4f}, {self._max_rad[j]:.4f}]"
            )
        # 1.5 × the rated speed: the last cycle's real duration jitters.
        too_fast = np.abs(target - self._setpoint_rad) > self._max_velocity * dt_s * 1.5 + 1e-9
        if too_fast.any():
            j = int(np.argmax(too_fast))
            speed = abs(target[j] - self._setpoint_rad[j]) / dt_s
            raise MotionAbortedError(
                f"stream setpoint for {self.joint_names[j]} moves at {speed:.3f} rad/s, "
                f"over max_velocity_rad_s {self._max_velocity[j]:.3f}"
            )
        return target
