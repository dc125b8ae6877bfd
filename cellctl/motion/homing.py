"""Homing of the seven joints in an ordered sequence, through the servo link.

Joints home in ascending ``home_sequence``; joints with the same number home
together (one worker per joint, drive-side CiA 402 homing mode 6 via
``ServoLink.home``).  A joint with ``absolute_encoder: true`` needs no
search: it is homed on its current position with the home offset = what the
encoder reads now (method 37), so nothing moves and the reading is kept.
"Homed" is the drive's position-valid bit (statusword bit 15): the drive
forgets it when it loses power, and so does :meth:`HomingSequencer.homed`.

Ending safe: with a ``home_posture_rad`` (the cell's taught home posture,
inside the safe volume), each group's joints go straight from where their
search ended (the home switch) to their home-posture angles as soon as they
are referenced, at ``move_speed_fraction`` of their speed limits, so a full
homing ends with the arm in the home posture and never waits stretched out at
the switches.  Every such move is checked before it starts: soft limits of
the referenced joints, and the safe volume (``workspace``) once every joint's
position is known.

Progress: :attr:`HomingStatus.joints` gives each joint's step in words
(``waiting``, ``searching the home switch``, ``referenced``, ``moving to the
home posture``, ``at the home posture``, ``failed``, ``aborted``).

A second home request while a sequence runs is refused (SupervisorError);
:meth:`HomingSequencer.abort` quick-stops the drives and cancels the whole
sequence (no further group starts).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from cellctl.errors import KNOWN_ERRORS, MotionError, SupervisorError
from cellctl.kinematics.config import ArmConfig
from cellctl.logs import get_logger
from cellctl.motion.streaming import MotionExecutor
from cellctl.motion.trajectory import plan_joint_move

HOMING_ON_CURRENT_POSITION = 37  # CiA 402-2 method 37
# Real seconds granted to a group's move to the home posture beyond HOME_MOVE_STRETCH x its duration.
HOME_MOVE_MARGIN_S = 30.0
# A late servo cycle stretches a streamed move (the trajectory waits): up to this factor is allowed.
HOME_MOVE_STRETCH = 5.0
# At rest after the search: joints slower than this, held setpoints this close to the positions.
REST_SPEED_RAD_S = 1e-3
REST_LAG_RAD = 1e-3


@dataclass
class HomingStatus:
    state: str = "idle"  # idle | homing | done | aborted | failed
    done: list[str] = field(default_factory=list)
    error: str = ""
    #: joint -> its step in words (see the module docstring), for the joints of this sequence.
    joints: dict[str, str] = field(default_factory=dict)


class HomingSequencer:
    def __init__(self, link, arm: ArmConfig, *, enable_timeout_s: float = 3.0, home_posture_rad=None,
                 workspace=None, move_speed_fraction: float = 0.2) -> None:
        self.link = link
        self.arm = arm
        self.enable_timeout_s = enable_timeout_s
        self.home_posture_rad = None if home_posture_rad is None else np.asarray(home_posture_rad, dtype=float)
        if self.home_posture_rad is not None and self.home_posture_rad.shape != (len(arm.joint_names),):
            raise ValueError(f"home posture: {len(arm.joint_names)} joint angles expected, "
                             f"got {self.home_posture_rad.shape}")
        self.workspace = workspace
        self.move_speed_fraction = move_speed_fraction
        self.log = get_logger("homing")
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._abort = threading.Event()
        self.status = HomingStatus()

    # --------------------------------------------------------------- queries
    @property
    def active(self) -> bool:
        return self.status.state == "homing"

    def homed(self) -> dict[str, bool]:
        return {name: state.homed for name, state in self.link.states().items()}

    def all_homed(self) -> bool:
        return all(self.homed().values())

    def groups(self, joints: list[str] | None = None) -> list[list[str]]:
        """The order: lists of joints that home together, by ascending sequence number."""
        wanted = self.arm.joint_names if joints is None else list(joints)
        for name in wanted:
            self.arm.joint_index(name)  # ValueError naming the joints for a wrong name
        by_sequence: dict[int, list[str]] = {}
        for joint in self.arm.joints:
            if joint.name in wanted:
                by_sequence.setdefault(joint.home_sequence, []).append(joint.name)
        return [by_sequence[k] for k in sorted(by_sequence)]

    # -------------------------------------------------------------- commands
    def start(self, joints: list[str] | None = None) -> None:
        """Start the sequence in the background; refused while one runs."""
        groups = self.groups(joints)
        with self._lock:
            if self.active:
                raise SupervisorError(f"homing already in progress ({', '.join(self.status.done) or 'no joint'} "
                                      "done so far); abort it first")
            self._abort.clear()
            self.status = HomingStatus(state="homing", joints={name: "waiting" for group in groups for name in group})
            self._thread = threading.Thread(target=self._run, args=(groups,), name="cellctl-homing", daemon=True)
            self._thread.start()

    def wait(self, timeout_s: float) -> HomingStatus:
        """Wait for the sequence; raise MotionError if it failed or was aborted."""
        thread = self._thread
        if thread is not None:
            thread.join(timeout_s)
            if thread.is_alive():
                raise MotionError(f"homing still running after {timeout_s} s")
            self._thread = None
        if self.status.state in ("failed", "aborted"):
            raise MotionError(f"homing {self.status.state}: {self.status.error}")
        return self.status

    def home(self, joints: list[str] | None = None, timeout_s: float = 300.0) -> HomingStatus:
        self.start(joints)
        return self.wait(timeout_s)

    def abort(self) -> None:
        """Cancel the whole sequence: quick stop now, no further group starts."""
        if not self.active:
            return
        self._abort.set()
        self.link.quick_stop()
        self.log.warning("homing aborted")

    # ---------------------------------------------------------------- worker
    def _run(self, groups: list[list[str]]) -> None:
        try:
            self.link.enable(timeout_s=self.enable_timeout_s)
            for group in groups:
                if self._abort.is_set():
                    break
                errors: dict[str, str] = {}
                workers = [threading.Thread(target=self._home_joint, args=(name, errors),
                                            name=f"cellctl-homing-{name}", daemon=True) for name in group]
                for worker in workers:
                    worker.start()
                for worker in workers:
                    worker.join()
                if self._abort.is_set():
                    break
                if errors:
                    name = sorted(errors)[0]
                    for failed in errors:
                        self.status.joints[failed] = "failed"
                    self._finish("failed", f"joint {name} failed while searching the home switch: {errors[name]}")
                    return
                self.status.done += group
                if self.home_posture_rad is not None and not self._abort.is_set():
                    self._move_to_home_posture(group)
            if self._abort.is_set():
                self._finish("aborted", f"cancelled by abort after {', '.join(self.status.done) or 'no joint'}")
            else:
                self._finish("done", "")
        except KNOWN_ERRORS as err:
            for name, step in self.status.joints.items():
                if step not in ("at the home posture", "referenced", "waiting"):
                    self.status.joints[name] = "aborted" if self._abort.is_set() else "failed"
            self._finish("aborted" if self._abort.is_set() else "failed", str(err))

    def _move_to_home_posture(self, group: list[str]) -> None:
        """The just-referenced ``group`` straight to its home-posture angles (the other
        joints hold).  Soft limits of every referenced joint are checked before the move,
        the safe volume once every joint is referenced; a refusal fails the homing
        (MotionError naming the joints), nothing moved."""
        indexes = [self.arm.joint_index(name) for name in group]
        self._wait_at_rest(group)
        q0 = np.asarray(self.link.positions_rad(), dtype=float)
        goal = q0.copy()
        goal[indexes] = self.home_posture_rad[indexes]
        if np.max(np.abs(goal - q0)) < 1e-6:
            for name in group:
                self.status.joints[name] = "at the home posture"
            return
        states = self.link.states()
        homed = np.array([bool(states[name].homed) for name in self.arm.joint_names])
        move = plan_joint_move(self.arm, q0, goal, speed_fraction=self.move_speed_fraction, position_limits=False)
        executor = MotionExecutor(self.link, self.arm, self.workspace if np.all(homed) else None,
                                  require_homed=False, soft_limits=homed)
        names = ", ".join(group)
        for name in group:
            self.status.joints[name] = "moving to the home posture"
        try:
            speed = float(getattr(self.link.clock, "speed", 1.0) or 1.0)
            executor.run(move, HOME_MOVE_STRETCH * move.duration_s / speed + HOME_MOVE_MARGIN_S)
        except (*KNOWN_ERRORS, ValueError) as err:
            for name in group:
                self.status.joints[name] = "aborted" if self._abort.is_set() else "failed"
            raise MotionError(f"joints {names} referenced, but the move to the home posture "
                              f"({', '.join(f'{math.degrees(goal[i]):.1f}' for i in indexes)} deg) failed: {err}") from err
        for name in group:
            self.status.joints[name] = "at the home posture"
        self.log.info("homing group at the home posture", joints=names)

    def _wait_at_rest(self, group: list[str], timeout_s: float = 2.0) -> None:
        """The search ends with the drive's own deceleration: plan the move from standstill,
        once the held setpoints have caught up with the positions (the stream's first
        setpoint must not jump from them)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not self._abort.is_set():
            moving = np.abs(np.asarray(self.link.velocities_rad_s(), dtype=float))
            lag = np.abs(np.asarray(self.link.setpoints_rad()) - np.asarray(self.link.positions_rad()))
            if float(np.max(moving)) < REST_SPEED_RAD_S and float(np.max(lag)) < REST_LAG_RAD:
                return
            time.sleep(0.01)
        self.log.warning("homing group not at rest before its move", joints=", ".join(group))

    def move_timeout_s(self) -> float:
        """Real seconds the moves to the home posture may take at most (one per group,
        each joint across its whole range), for the callers' overall timeout."""
        if self.home_posture_rad is None:
            return 0.0
        groups = self.groups()
        span = self.arm.upper_rad - self.arm.lower_rad
        slowest = max(float(np.max(span / (self.arm.max_speed_rad_s * self.move_speed_fraction))), 1.0)
        return len(groups) * (HOME_MOVE_STRETCH * slowest + HOME_MOVE_MARGIN_S)

    def _home_joint(self, name: str, errors: dict[str, str]) -> None:
        joint = self.arm.joints[self.arm.joint_index(name)]
        self.status.joints[name] = ("referenced on its absolute encoder" if joint.absolute_encoder
                                    else "searching the home switch")
        try:
            if joint.absolute_encoder:
                reading = float(self.link.positions_rad()[self.arm.joint_index(name)])
                self.link.home(name, method=HOMING_ON_CURRENT_POSITION, offset_rad=reading,
                               timeout_s=joint.home_timeout_s)
            else:
                self.link.home(name, method=joint.home_method, speed_rad_s=joint.home_speed_rad_s,
                               timeout_s=joint.home_timeout_s)
        except (*KNOWN_ERRORS, ValueError) as err:
            errors[name] = str(err)
            return
        self.status.joints[name] = "referenced"

    def _finish(self, state: str, error: str) -> None:
        with self._lock:
            self.status.state = state
            self.status.error = error
        (self.log.info if state == "done" else self.log.warning)("homing finished", state=state, error=error)
