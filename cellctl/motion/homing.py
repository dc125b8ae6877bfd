"""Homing of the seven joints in an ordered sequence, through the servo link.

Joints home in ascending ``home_sequence``; joints with the same number home
together (one worker per joint, drive-side CiA 402 homing mode 6 via
``ServoLink.home``).  A joint with ``absolute_encoder: true`` needs no
search: it is homed on its current position with the home offset = what the
encoder reads now (method 37), so nothing moves and the reading is kept.
"Homed" is the drive's position-valid bit (statusword bit 15): the drive
forgets it when it loses power, and so does :meth:`HomingSequencer.homed`.

A second home request while a sequence runs is refused (SupervisorError);
:meth:`HomingSequencer.abort` quick-stops the drives and cancels the whole
sequence (no further group starts).
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

from cellctl.errors import KNOWN_ERRORS, MotionError, SupervisorError
from cellctl.kinematics.config import ArmConfig
from cellctl.logs import get_logger

HOMING_ON_CURRENT_POSITION = 37  # CiA 402-2 method 37


@dataclass
class HomingStatus:
    state: str = "idle"  # idle | homing | done | aborted | failed
    done: list[str] = field(default_factory=list)
    error: str = ""


class HomingSequencer:
    def __init__(self, link, arm: ArmConfig, *, enable_timeout_s: float = 3.0) -> None:
        self.link = link
        self.arm = arm
        self.enable_timeout_s = enable_timeout_s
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
            self.status = HomingStatus(state="homing")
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
                    self._finish("failed", f"joint {name}: {errors[name]}")
                    return
                self.status.done += group
            if self._abort.is_set():
                self._finish("aborted", f"cancelled by abort after {', '.join(self.status.done) or 'no joint'}")
            else:
                self._finish("done", "")
        except KNOWN_ERRORS as err:
            self._finish("aborted" if self._abort.is_set() else "failed", str(err))

    def _home_joint(self, name: str, errors: dict[str, str]) -> None:
        joint = self.arm.joints[self.arm.joint_index(name)]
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

    def _finish(self, state: str, error: str) -> None:
        with self._lock:
            self.status.state = state
            self.status.error = error
        (self.log.info if state == "done" else self.log.warning)("homing finished", state=state, error=error)
