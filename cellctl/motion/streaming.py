"""Trajectories → the servo link's cyclic setpoint stream (drivers/servo/cycle.py).

:class:`MotionExecutor` is the one place where a planned motion meets the
arm.  Before anything moves it checks the joint limits of the samples
(:func:`~cellctl.motion.trajectory.check_limits`), the safe range along the
whole path (:class:`~cellctl.motion.workspace.Workspace`), that every joint
is homed, and that the measured position matches the trajectory's start
within ``start_tolerance_rad``.  While streaming, the setpoint source
supervises the following error (|commanded − actual| per joint, bound
``following_error_max_rad``): over the bound the stream is aborted and the
drives quick-stop.  :meth:`MotionHandle.stop` ends a motion under control:
the source switches to a jerk-limited stop trajectory from the current
velocity (:func:`~cellctl.motion.trajectory.plan_stop`).

On a link that plays its streams ahead of time (``link.lookahead``: the
servo streamer process, :mod:`drivers.servo.streamer`) the source is called
ahead of the motion in this process, so the following error is supervised
by the streamer itself (the bound is handed over with the stream) and
:meth:`MotionHandle.stop` asks the streamer for its jerk-limited stop from
the state it is in (:func:`start_stream` chooses).

Otherwise the source runs in the link's cycle thread (``source(cycle_index, t_s)``);
it samples the trajectory at the link clock's time (so a plant clock K×
faster than real time is followed), except that one cycle never advances it
by more than 1.5 servo periods: a late cycle stretches the motion instead of
making the setpoint jump (``StreamStats.stretched_s`` says by how much).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from cellctl.errors import MotionError, SupervisorError
from cellctl.kinematics.config import ArmConfig
from cellctl.logs import get_logger
from cellctl.motion.trajectory import JointTrajectory, check_limits, plan_stop


MAX_ADVANCE_PERIODS = 1.5


class FollowingError(MotionError):
    """|commanded − actual| exceeded its bound; the drives were quick-stopped."""


def plays_ahead(link) -> bool:
    """Whether ``link`` calls stream sources ahead of the motion (the servo streamer)."""
    return bool(getattr(link, "lookahead", False))


def start_stream(link, source, *, following_error_max_rad=None, interactive: bool = False) -> None:
    """``link.start_stream(source)``, telling a link that plays ahead the following-error
    bound it must supervise and whether the stream is interactive (a jog: a short look-ahead)."""
    if plays_ahead(link):
        link.start_stream(source, following_error_max_rad=following_error_max_rad, interactive=interactive)
    else:
        link.start_stream(source)


def stream_failure(error: Exception) -> MotionError:
    """The link's stream error in the motion layer's words (a following error stays one)."""
    if type(error).__name__ == "FollowingErrorFault":  # the streamer's check (drivers.servo.streamer.playback)
        return FollowingError(str(error))
    return MotionError(f"motion aborted: {error}")


@dataclass
class StreamStats:
    cycles: int = 0
    max_following_error_rad: np.ndarray = field(default_factory=lambda: np.zeros(7))
    stopped_early: bool = False
    stretched_s: float = 0.0  # link time lost to late cycles (the motion took that much longer)


class _TrajectorySource:
    """The callable handed to ``ServoLink.start_stream``."""

    def __init__(self, executor: "MotionExecutor", trajectory: JointTrajectory) -> None:
        self.executor = executor
        self.arm = executor.arm
        self.trajectory = trajectory
        self.stop_requested = threading.Event()
        self.stop_trajectory: JointTrajectory | None = None
        self.stop_t0 = 0.0
        self.stats = StreamStats()
        self.last_t = 0.0
        self.tau = 0.0
        self.sent: deque = deque(maxlen=2)
        self.failure: FollowingError | None = None
        self.supervise = not plays_ahead(executor.link)  # else the streamer checks the following error

    def __call__(self, cycle_index: int, t_s: float):
        link = self.executor.link
        self.stats.cycles = cycle_index + 1
        # Trajectory time follows the link clock, but advances at most 1.5
        # periods per cycle: a late cycle (a busy CPU) stretches the motion
        # instead of making the setpoint jump (the drives would fault on it).
        if cycle_index > 0:
            elapsed = max(t_s - self.last_t, 0.0)
            step = min(elapsed, MAX_ADVANCE_PERIODS * self.trajectory.period_s)
            self.tau += step
            self.stats.stretched_s += elapsed - step
        self.last_t = t_s
        t_s = self.tau
        if self.supervise:
            self._check_following_error(cycle_index, t_s)
        if self.stop_requested.is_set() and self.stop_trajectory is None:
            k = min(self.trajectory.count - 1, int(t_s / self.trajectory.period_s))
            self.stop_trajectory = plan_stop(self.arm, *self.trajectory.state_at(k))
            self.stop_t0 = k * self.trajectory.period_s
            self.stats.stopped_early = True
        if self.stop_trajectory is not None:
            tau = t_s - self.stop_t0
            if tau > self.stop_trajectory.duration_s + self.trajectory.period_s:
                raise StopIteration
            return self._sent(self.stop_trajectory.sample(tau))
        if t_s > self.trajectory.duration_s + self.trajectory.period_s:
            raise StopIteration
        return self._sent(self.trajectory.sample(t_s))

    def _check_following_error(self, cycle_index: int, t_s: float) -> None:
        link = self.executor.link
        # Following error = position demand − position actual (CiA 402 0x60F4).
        # The actual position came with the TPDO of the last SYNC; the demand
        # in force then is the target that SYNC applied, i.e. the setpoint
        # handed out two calls ago (one call ago went out with that SYNC).
        actual = link.positions_rad()
        commanded = self.sent[0] if len(self.sent) == 2 else link.setpoints_rad()
        error = np.abs(commanded - actual)
        np.maximum(self.stats.max_following_error_rad, error, out=self.stats.max_following_error_rad)
        over = error > self.arm.following_error_max_rad
        if cycle_index > 0 and np.any(over):
            i = int(np.argmax(error - self.arm.following_error_max_rad))
            self.failure = FollowingError(
                f"following error on joint {self.arm.joint_names[i]}: {error[i]:.4f} rad > "
                f"{self.arm.following_error_max_rad[i]:.4f} rad at t={t_s:.3f} s"
            )
            link.request_quick_stop()  # at once, from the cycle thread (it cannot wait here for the confirmation)
            raise self.failure

    def _sent(self, setpoint: np.ndarray) -> np.ndarray:
        self.sent.append(setpoint)
        return setpoint


class MotionHandle:
    """A running motion: :meth:`stop` (controlled), :meth:`wait`."""

    def __init__(self, executor: "MotionExecutor", source: _TrajectorySource) -> None:
        self._executor = executor
        self._source = source

    @property
    def stats(self) -> StreamStats:
        return self._source.stats

    def stop(self) -> None:
        """Decelerate under control (within the limits) and end the motion."""
        self._source.stop_requested.set()
        if plays_ahead(self._executor.link):
            self._source.stats.stopped_early = True
            self._executor.link.decelerate_stream()

    def wait(self, timeout_s: float) -> StreamStats:
        """Block until the motion ends; raise what stopped it (FollowingError, a drive fault)."""
        link = self._executor.link
        if not link.wait_stream(timeout_s):
            self.stop()
            link.wait_stream(1.0)
            link.stop_stream()
            raise MotionError(f"motion did not finish within {timeout_s} s; stopped")
        if self._source.failure is not None:
            raise self._source.failure
        error = link.stream_error
        if error is not None:
            raise stream_failure(error) from error
        return self._source.stats


class MotionExecutor:
    """Checks and streams :class:`JointTrajectory` objects to a ServoLink."""

    def __init__(self, link, arm: ArmConfig, workspace=None, *, require_homed: bool = True,
                 soft_limits=True) -> None:
        self.link = link
        self.arm = arm
        self.workspace = workspace
        self.require_homed = require_homed
        self.soft_limits = soft_limits  # True, or per joint (homed joints only, for jogging)
        self.log = get_logger("motion")

    def check(self, trajectory: JointTrajectory) -> None:
        """Every refusal that must come BEFORE any motion."""
        if abs(trajectory.period_s - self.link.config.period_s) > 1e-12:
            raise MotionError(f"trajectory sampled at {trajectory.period_s} s but the servo period is "
                              f"{self.link.config.period_s} s")
        check_limits(self.arm, trajectory, position_limits=self.soft_limits)
        if self.workspace is not None:
            self.workspace.check_trajectory(trajectory)
        if self.require_homed:
            unhomed = [name for name, state in self.link.states().items() if not state.homed]
            if unhomed:
                raise SupervisorError(f"cannot move: joints not homed: {', '.join(unhomed)}")
        measured = self.link.positions_rad()
        difference = np.abs(measured - trajectory.start_rad)
        if np.any(difference > self.arm.start_tolerance_rad):
            i = int(np.argmax(difference))
            raise MotionError(
                f"refused: the trajectory starts {math.degrees(difference[i]):.2f} deg away from where joint "
                f"{self.arm.joint_names[i]} is (measured {math.degrees(measured[i]):.2f} deg, planned "
                f"{math.degrees(trajectory.start_rad[i]):.2f} deg; tolerance "
                f"{math.degrees(self.arm.start_tolerance_rad):.2f} deg)"
            )

    def start(self, trajectory: JointTrajectory) -> MotionHandle:
        self.check(trajectory)
        source = _TrajectorySource(self, trajectory)
        start_stream(self.link, source, following_error_max_rad=self.arm.following_error_max_rad)
        self.log.info("motion started", kind=trajectory.kind, duration_s=round(trajectory.duration_s, 3))
        return MotionHandle(self, source)

    def run(self, trajectory: JointTrajectory, timeout_s: float | None = None) -> StreamStats:
        """Check, stream and wait; ``timeout_s`` (real seconds) defaults to 3 × duration + 2 s."""
        handle = self.start(trajectory)
        speed = float(getattr(self.link.clock, "speed", 1.0) or 1.0)
        return handle.wait(timeout_s or (3.0 * trajectory.duration_s / speed + 2.0))
