"""A jerk-limited stop from any state of the seven joints (ruckig, state to state).

The stop is ruckig's velocity interface with target velocity and acceleration
zero: from the current position, velocity and acceleration of each joint to
rest, within each joint's acceleration and jerk limits, all joints ending
together.  Only ruckig's state-to-state calculation is used (the PyPI wheel
sends waypoint trajectories to a remote service; this never does).

>>> import numpy as np
>>> limits = StopLimits(np.full(7, 1.0), np.full(7, 4.0), np.full(7, 40.0))
>>> stop = plan_stop(np.zeros(7), np.array([0.5, 0, 0, 0, 0, 0, -0.2]), np.zeros(7), limits)
>>> 0.1 < stop.duration_s < 0.5
True
>>> position, velocity = stop.at(stop.duration_s)
>>> bool(np.all(np.abs(velocity) < 1e-9)), round(float(position[0]), 4) > 0
(True, True)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Trajectory

JOINTS = 7


@dataclass(frozen=True)
class StopLimits:
    """Per joint: rad/s, rad/s², rad/s³."""

    max_velocity: np.ndarray
    max_acceleration: np.ndarray
    max_jerk: np.ndarray


class StopTrajectory:
    """The planned stop; :meth:`at` samples it, the end state held after ``duration_s``."""

    def __init__(self, trajectory: Trajectory, start: np.ndarray) -> None:
        self._trajectory = trajectory
        self.start = start
        self.duration_s = float(trajectory.duration)

    def at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        position, velocity, _ = self._trajectory.at_time(min(max(t_s, 0.0), self.duration_s))
        return np.asarray(position), np.asarray(velocity)


def plan_stop(position: np.ndarray, velocity: np.ndarray, acceleration: np.ndarray,
              limits: StopLimits) -> StopTrajectory:
    """The stop from this state; raises ValueError when ruckig finds none (it
    always finds one for finite inputs and positive limits)."""
    inp = InputParameter(JOINTS)
    inp.control_interface = ControlInterface.Velocity
    inp.current_position = [float(x) for x in position]
    inp.current_velocity = [float(x) for x in velocity]
    # Ruckig needs a reachable start: an acceleration estimated from three
    # setpoints may exceed the limit by noise, so clip it there.
    inp.current_acceleration = [float(x) for x in np.clip(acceleration, -limits.max_acceleration,
                                                          limits.max_acceleration)]
    inp.target_velocity = [0.0] * JOINTS
    inp.target_acceleration = [0.0] * JOINTS
    inp.max_velocity = [float(x) for x in np.maximum(limits.max_velocity, np.abs(velocity))]
    inp.max_acceleration = [float(x) for x in limits.max_acceleration]
    inp.max_jerk = [float(x) for x in limits.max_jerk]
    trajectory = Trajectory(JOINTS)
    result = Ruckig(JOINTS).calculate(inp, trajectory)
    if result not in (Result.Working, Result.Finished):
        raise ValueError(f"no jerk-limited stop from this state (ruckig: {result.name})")
    return StopTrajectory(trajectory, np.asarray(position, dtype=float))
