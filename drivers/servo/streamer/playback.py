"""The streamer's stream source: plays the shared ring on the link's cycle thread.

A :class:`RingPlayback` is the ``source(cycle_index, t_s)`` of the link's
stream (:mod:`drivers.servo.cycle`).  Each cycle it

* advances the stream time with the link clock, but by at most 1.5 servo
  periods (a late cycle stretches the motion instead of making a jump);
* checks the following error: the demand in force at the last SYNC (the
  setpoint handed out two cycles ago) against the position that SYNC's TPDO
  reported, per joint, against ``following_error_max_rad``; over it the
  drives are quick-stopped at once and the stream ends with
  :class:`FollowingErrorFault`;
* interpolates the ring's samples at the stream time;
* when the ring runs dry before the owner wrote its last sample (the owner
  late, stalled or dead), or when :meth:`decelerate` is called, it switches
  to a jerk-limited stop from the current state
  (:func:`~drivers.servo.streamer.stopping.plan_stop`) and ends the stream
  at rest; a starved stream ends with :class:`StreamStarvedError`, so its
  owner never takes an unfinished motion for a finished one.

Nothing here logs, allocates much, or blocks: it runs inside the 4 ms cycle.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from drivers.errors import MotionAbortedError
from drivers.servo.streamer import shared
from drivers.servo.streamer.stopping import StopLimits, StopTrajectory, plan_stop

MAX_ADVANCE_PERIODS = 1.5


class FollowingErrorFault(MotionAbortedError):
    """|demand − actual| of a joint exceeded its bound; the drives were quick-stopped."""


class StreamStarvedError(MotionAbortedError):
    """The ring ran dry before the stream's last sample; the arm was stopped, jerk-limited."""


class RingPlayback:
    """One stream ``gen`` of the ring in ``block``; see the module docstring."""

    def __init__(self, link, block: shared.SharedBlock, gen: int, *, period_s: float,
                 following_error_max_rad: np.ndarray, limits: StopLimits) -> None:
        self.link = link
        self.block = block
        self.gen = gen
        self.period_s = period_s
        self.following_error_max_rad = np.asarray(following_error_max_rad, dtype=float)
        self.limits = limits
        self.tau = 0.0
        self.last_t = 0.0
        self.sent: deque = deque(maxlen=3)  # (tau, setpoint) of the last three cycles
        self.stop: StopTrajectory | None = None
        self.stop_t0 = 0.0
        self.stop_requested = False
        self.failure: MotionAbortedError | None = None
        self.finished = False
        self.max_following_error_rad = np.zeros(len(self.following_error_max_rad))
        self.stretched_s = 0.0

    def decelerate(self) -> None:
        """Stop under control from the next cycle (any thread)."""
        self.stop_requested = True

    # ------------------------------------------------------------ the cycle
    def __call__(self, cycle_index: int, t_s: float):
        if cycle_index > 0:
            elapsed = max(t_s - self.last_t, 0.0)
            step = min(elapsed, MAX_ADVANCE_PERIODS * self.period_s)
            self.tau += step
            self.stretched_s += elapsed - step
        self.last_t = t_s
        self._check_following_error(cycle_index)
        header = self.block.header
        if self.stop is None and self.stop_requested:
            self._begin_stop(None)
        if self.stop is not None:
            return self._stopping()
        index = self.tau / self.period_s
        k = int(index)
        count = int(header[shared.H_WRITE_COUNT]) if header[shared.H_WRITE_GEN] == self.gen else -1
        final = header[shared.H_FINAL] == 1 and count >= 0
        header[shared.H_READ_POS] = k
        if count > 0 and k + 1 < count:
            a, b = self.block.sample(k), self.block.sample(k + 1)
            return self._sent(a + (b - a) * (index - k))
        if final and count > 0:
            if self.finished:
                raise StopIteration
            self.finished = True  # the last sample, once, then the stream ends holding it
            return self._sent(self.block.sample(count - 1).copy())
        self._begin_stop(StreamStarvedError(
            f"setpoint ring ran dry at sample {k} ({count} written, last not yet): the owner fell behind "
            "or is gone; the arm was brought to a jerk-limited stop"))
        return self._stopping()

    def _check_following_error(self, cycle_index: int) -> None:
        # CiA 402 0x60F4: position demand − position actual.  The actual came
        # with the TPDO of the last SYNC; the demand then in force is the
        # setpoint handed out two cycles ago (one cycle ago went with that SYNC).
        if cycle_index < 2 or len(self.sent) < 2:
            return
        demand = self.sent[-2][1]
        error = np.abs(demand - self.link.positions_rad())
        np.maximum(self.max_following_error_rad, error, out=self.max_following_error_rad)
        over = error - self.following_error_max_rad
        if np.any(over > 0):
            j = int(np.argmax(over))
            self.failure = FollowingErrorFault(
                f"following error on joint {self.link.joint_names[j]}: {error[j]:.4f} rad > "
                f"{self.following_error_max_rad[j]:.4f} rad at t={self.tau:.3f} s; the drives were quick-stopped")
            self.link.request_quick_stop()  # at once, from the cycle thread; it also ends the stream
            raise StopIteration

    def _state_now(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, velocity and acceleration of the demand, from the last three setpoints."""
        zeros = np.zeros(len(self.following_error_max_rad))
        if not self.sent:
            return self.link.setpoints_rad(), zeros, zeros
        (t2, p2) = self.sent[-1]
        if len(self.sent) < 2 or t2 <= self.sent[-2][0]:
            return p2, zeros, zeros
        (t1, p1) = self.sent[-2]
        v2 = (p2 - p1) / (t2 - t1)
        if len(self.sent) < 3 or t1 <= self.sent[-3][0]:
            return p2, v2, zeros
        (t0, p0) = self.sent[-3]
        v1 = (p1 - p0) / (t1 - t0)
        return p2, v2, (v2 - v1) / ((t2 - t0) / 2.0)

    def _begin_stop(self, reason: MotionAbortedError | None) -> None:
        position, velocity, acceleration = self._state_now()
        self.stop = plan_stop(position, velocity, acceleration, self.limits)
        self.stop_t0 = self.tau
        self.failure = reason
        self.block.header[shared.H_STOPPING] = 1

    def _stopping(self):
        t = self.tau - self.stop_t0
        if t > self.stop.duration_s + self.period_s:
            raise StopIteration
        position, _ = self.stop.at(t)
        return self._sent(position)

    def _sent(self, setpoint: np.ndarray) -> np.ndarray:
        self.sent.append((self.tau, setpoint))
        return setpoint
