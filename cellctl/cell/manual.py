"""Manual motion (homing and jogging outside Production) as the cell owns it.

* :class:`ManualMotion` -- what the cell needs from a manual-motion layer;
  ``done(ok, reason)`` is called once when a started motion ends.
* :class:`LinkMotion` -- on the motion layer
  (:class:`~cellctl.motion.homing.HomingSequencer`,
  :class:`~cellctl.motion.jog.Jogger`) and a connected servo link.
* :class:`DryRunMotion` -- without devices: homing is instantaneous (the
  joints take the home posture), steps move a joint table.

Homing ends in the cell's home posture (``cycle.home_joints_deg``, by default
the taught observation posture; :func:`home_posture_deg` checks it against
the joint limits and the safe volume at start-up): each group of joints goes
there as soon as it is referenced (:class:`~cellctl.motion.homing.HomingSequencer`).

Rules of :class:`LinkMotion`:

* One manual motion at a time: a second request while one runs is refused
  (SupervisorError naming what runs), except the keep-alives of a continuous
  jog of the same joint.
* Homing, incremental joint steps and Cartesian steps run in one worker
  thread; ``done(ok, reason)`` is called once when they end.  Every error of
  the motion layer (``refused: … beyond its soft limit``, the safe range,
  following errors, drive faults) reaches ``done(False, str(err))``.
* A continuous jog runs in the link's cycle (the Jogger's velocity tracker);
  each :meth:`LinkMotion.jog_joint` call is a keep-alive, and without one
  within ``jog.keepalive_timeout_s`` (200 ms of real time, also on a plant
  simulated at K × real time) the arm decelerates by itself (the deadman).
  The speed in deg/s is converted to a fraction of the joint's jog speed and
  clamped to it (``motion_detail`` in :meth:`LinkMotion.status` and a log
  line say so).
* :meth:`LinkMotion.abort` (E-stop, Abort) cancels homing (no further group
  starts) and quick-stops a running step or jog; it never raises.
* :meth:`LinkMotion.jog_stop` ends a continuous jog under control; an
  incremental step (at most 30° / 100 mm at reduced speed) runs to its end.

Checked before anything moves (a refusal raises at the request, in degrees
and mm): the drives enabled (Reset enables them, homing enables them itself;
after an abort the refusal names ``cellctl reset``), a step's end within the
joint's limit (the soft limit when homed, the drive's range when not), a
continuous jog not pushing against a limit or out of the safe volume.  A new
motion clears the last one's ``motion_error``; ``jog`` in :meth:`LinkMotion.status`
tells how the last continuous jog ended (``number`` counts jogs, ``ended`` is
the reason: the deadman, a jog stop, a limit or the safe range).
An unknown joint name is bad input (:class:`~cellctl.errors.InputError`).
"""

from __future__ import annotations

import math
import threading
from typing import Any, Callable, Protocol

import numpy as np

from cellctl.errors import KNOWN_ERRORS, InputError, MotionError, SupervisorError
from cellctl.logs import get_logger
from cellctl.motion.homing import HomingSequencer
from cellctl.motion.jog import Jogger
from cellctl.motion.streaming import MotionExecutor
from cellctl.motion.trajectory import plan_joint_move
from cellctl.motion.workspace import Workspace

log = get_logger("cell.manual")

Done = Callable[[bool, str], None]

CARTESIAN_AXES = ("x", "y", "z", "rz")
FRAMES = ("hand", "world")
# Real seconds granted to a step beyond its own timeout before close() gives up on the worker.
JOIN_MARGIN_S = 5.0
STEP_TIMEOUT_S = 30.0
JOG_STOP_TIMEOUT_S = 3.0


class ManualMotion(Protocol):
    """Homing and jogging, as the cell drives them; ``done(ok, reason)`` once per started motion."""

    def home(self, joints: list[str] | None, done: Done) -> None: ...
    def step_joint(self, joint: str, step_deg: float, done: Done) -> None: ...
    def jog_joint(self, joint: str, speed_deg_s: float) -> None: ...
    def step_cartesian(self, axis: str, step: float, frame: str, done: Done) -> None: ...
    def jog_stop(self) -> None: ...
    def abort(self) -> None: ...
    def active(self) -> bool: ...
    def status(self) -> dict[str, Any]: ...
    def close(self) -> None: ...


class DryRunMotion:
    """:class:`ManualMotion` without devices: homing is instantaneous, steps move a joint table."""

    def __init__(self, joints: tuple[str, ...], home_posture_deg=None) -> None:
        self._joints_deg = {name: 0.0 for name in joints}
        self._home_deg = dict(zip(joints, home_posture_deg)) if home_posture_deg is not None else {}
        self._homed = {name: False for name in joints}
        self._jog_speed_deg_s: dict[str, float] = {}

    def home(self, joints: list[str] | None, done: Done) -> None:
        for name in [self._joint(j) for j in joints] if joints else list(self._homed):
            self._joints_deg[name] = self._home_deg.get(name, 0.0)
            self._homed[name] = True
        done(True, "")

    def step_joint(self, joint: str, step_deg: float, done: Done) -> None:
        self._joints_deg[self._joint(joint)] += _finite(step_deg, "step_deg")
        done(True, "")

    def jog_joint(self, joint: str, speed_deg_s: float) -> None:
        self._jog_speed_deg_s[self._joint(joint)] = _finite(speed_deg_s, "speed_deg_s")

    def step_cartesian(self, axis: str, step: float, frame: str, done: Done) -> None:
        _check_cartesian(axis, frame)
        _finite(step, "step")
        done(True, "")

    def jog_stop(self) -> None:
        self._jog_speed_deg_s.clear()

    def abort(self) -> None:
        self._jog_speed_deg_s.clear()

    def active(self) -> bool:
        return bool(self._jog_speed_deg_s)

    def status(self) -> dict[str, Any]:
        return {"homed": dict(self._homed), "joints_deg": dict(self._joints_deg),
                "motion": "jogging" if self._jog_speed_deg_s else "idle", "motion_detail": "",
                "motion_error": "", "homing_error": "",
                "homing_joints": {name: "at the home posture" for name, h in self._homed.items() if h},
                "homing_timeout_s": 1.0}

    def close(self) -> None:
        self._jog_speed_deg_s.clear()

    def _joint(self, name: str) -> str:
        if name not in self._homed:
            raise InputError(f"unknown joint {name!r}; joints are {', '.join(self._homed)}")
        return name


def _check_cartesian(axis: str, frame: str) -> None:
    if axis not in CARTESIAN_AXES:
        raise SupervisorError(f"axis {axis!r} is not one of {', '.join(CARTESIAN_AXES)}")
    if frame not in FRAMES:
        raise SupervisorError(f"frame {frame!r} is not one of {', '.join(FRAMES)}")


class LinkMotion:
    """:class:`ManualMotion` on a servo link.

    ``link``: a connected :class:`drivers.servo.link.ServoLink`; ``kin``: a
    :class:`~cellctl.kinematics.ik.Pa10Kinematics` (its ``arm`` gives the
    joints, limits, homing order and jog settings); ``workspace``: the safe
    range of 002, by default the arm configuration's own (every Cartesian
    step and every jog of a fully homed arm is checked against it).
    """

    def __init__(self, link, kin, workspace: Workspace | None = None, *, home_posture_deg=None,
                 home_speed_fraction: float = 0.2) -> None:
        self.link = link
        self.kin = kin
        self.arm = kin.arm
        self.workspace = workspace if workspace is not None else Workspace(kin)
        home = None if home_posture_deg is None else np.radians(np.asarray(home_posture_deg, dtype=float))
        self.homing = HomingSequencer(link, self.arm, home_posture_rad=home, workspace=self.workspace,
                                      move_speed_fraction=home_speed_fraction)
        self.jogger = Jogger(link, _real_time_deadman(kin, link), self.workspace, homing=self.homing)
        self._lock = threading.Lock()
        self._worker: threading.Thread | None = None
        self._kind = "idle"  # idle | homing | moving (the worker's motion)
        self._running = ""  # what the worker runs, in words
        self._jog_joint: str | None = None
        self._jog_detail = ""
        self._error = ""
        self._homing_error = ""
        self._aborted = threading.Event()
        self._joints_deg = {name: 0.0 for name in self.arm.joint_names}
        self._jog_number = 0  # continuous jogs started
        self._jog_ended = ""  # how the last one ended
        self._closed = False

    # ------------------------------------------------------------- requests
    def home(self, joints: list[str] | None, done: Done) -> None:
        names = None if joints is None else [self._joint(name) for name in joints]
        what = f"homing {', '.join(names) if names else 'all joints'}"
        with self._lock:
            self._refuse_if_busy(what)
            self._aborted.clear()
            # Started here, not in the worker: an abort right after this call finds it active.
            self.homing.start(names)
            self._start_worker("homing", what, self._run_homing, done)

    def step_joint(self, joint: str, step_deg: float, done: Done) -> None:
        name = self._joint(joint)
        step = _finite(step_deg, "step_deg")
        what = f"step of {name} by {step:+g} deg"
        with self._lock:
            self._refuse_if_busy(what)
            self._require_enabled(what)
            self.jogger.check_step_joint(name, math.radians(step))  # SafetyRangeError, in degrees
            self._aborted.clear()
            self._start_worker("moving", what,
                               lambda: self.jogger.step_joint(name, math.radians(step), timeout_s=STEP_TIMEOUT_S), done)

    def step_cartesian(self, axis: str, step: float, frame: str, done: Done) -> None:
        _check_cartesian(axis, frame)
        amount = _finite(step, "step")
        translation_mm = np.zeros(3)
        rotation_rad = np.zeros(3)
        if axis == "rz":
            rotation_rad[2] = math.radians(amount)
            what = f"rotation about {frame} z by {amount:+g} deg"
        else:
            translation_mm["xyz".index(axis)] = amount
            what = f"step along {frame} {axis} by {amount:+g} mm"
        with self._lock:
            self._refuse_if_busy(what)
            self._require_enabled(what)
            self._aborted.clear()
            self._start_worker("moving", what, lambda: self.jogger.step_cartesian(
                translation_mm, rotation_rad, frame=frame, timeout_s=STEP_TIMEOUT_S), done)

    def move_joints(self, goal_deg, what: str, done: Done, *, max_speed_fraction: float = 1.0) -> None:
        """A joint move of the homed arm to ``goal_deg`` (S1..W2) at manual speed (the tool at
        most ``jog.manual_tool_speed_max_mm_s``, the joints at most ``max_speed_fraction`` of
        the jog speed); the soft limits and the safe volume are checked over the whole move
        before anything moves (a refusal raises here, nothing moved)."""
        goal = np.radians(np.asarray(goal_deg, dtype=float))
        if goal.shape != (len(self.arm.joint_names),) or not np.all(np.isfinite(goal)):
            raise SupervisorError(f"{what} refused: {len(self.arm.joint_names)} finite joint angles needed")
        with self._lock:
            self._refuse_if_busy(what)
            self._require_enabled(what)
            q0 = np.asarray(self.link.positions_rad(), dtype=float)
            move = self.jogger._manual_speed(
                lambda f: plan_joint_move(self.arm, q0, goal, speed_fraction=f * max_speed_fraction))
            executor = MotionExecutor(self.link, self.arm, self.workspace)
            executor.check(move)  # limits, safe volume, homed: refused before anything moves
            self._aborted.clear()
            self._start_worker("moving", what, lambda: executor.run(move), done)

    def jog_joint(self, joint: str, speed_deg_s: float) -> None:
        """Start or keep alive a continuous jog of ``joint`` (a new speed applies at once)."""
        name = self._joint(joint)
        speed = _finite(speed_deg_s, "speed_deg_s")
        i = self.arm.joint_index(name)
        jog_speed_deg_s = math.degrees(self.arm.max_speed_rad_s[i] * self.arm.jog.joint_speed_fraction)
        fraction = speed / jog_speed_deg_s
        detail = f"jog {name} at {speed:+g} deg/s"
        if abs(fraction) > 1.0:
            fraction = math.copysign(1.0, fraction)
            detail = (f"jog {name} at {fraction * jog_speed_deg_s:+.3g} deg/s (asked {speed:+g} deg/s, clamped to "
                      f"the joint's jog speed, {self.arm.jog.joint_speed_fraction:g} of its maximum)")
        with self._lock:
            self._reap_jog()
            if self._jog_joint is not None and self._jog_joint != name:
                raise SupervisorError(f"cannot jog {name}: the jog of {self._jog_joint} runs; stop it first")
            if self._jog_joint is None:
                self._refuse_if_busy(f"jog of {name}")
            if self._jog_joint is not None and self._jog_stopping():
                # The deadman or a jog stop ended this jog (the arm is decelerating): a late
                # keep-alive does not revive it; the operator starts a new jog once at rest.
                why = self.jogger.stop_reason or "jog stop requested"
                raise SupervisorError(f"the jog of {name} is stopping ({why}); jog again once the arm is at rest")
            if self._jog_joint is None:
                self._require_enabled(f"jog of {name}")
                self.jogger.check_jog_joint(name, fraction)  # at a limit, or out of the safe volume
                self._aborted.clear()
                self._error = ""
            try:
                self.jogger.jog_joint(name, fraction)
            except KNOWN_ERRORS as err:
                if _with_recovery(str(err)) == str(err):
                    raise
                raise SupervisorError(_with_recovery(str(err))) from err
            if self._jog_joint is None:
                self._jog_number += 1
                self._jog_ended = ""
            self._jog_joint = name
            if detail != self._jog_detail:
                (log.warning if "clamped" in detail else log.info)("manual jog", detail=detail)
            self._jog_detail = detail

    def jog_stop(self) -> None:
        """Controlled stop of a continuous jog; returns once the arm is at rest (no jog: nothing to do)."""
        with self._lock:
            if self._jog_joint is None:
                return
        # Not under the lock: status() must answer while the arm decelerates.
        try:
            self.jogger.stop(JOG_STOP_TIMEOUT_S)
        except MotionError as err:
            with self._lock:
                self._error = str(err)
            raise
        finally:
            with self._lock:
                self._end_jog()

    def abort(self) -> None:
        """E-stop / Abort: no further homing group, quick stop of a step or jog. Never raises."""
        self._aborted.set()
        try:
            self.homing.abort()  # quick-stops the drives while homing
            if self._worker_alive() or self.link.stream_running:
                self.link.quick_stop()  # ends the stream at once (the drives' quick-stop ramp)
        except Exception as err:
            log.error("manual motion abort: quick stop failed", error=f"{type(err).__name__}: {err}")

    def set_home_posture(self, posture_deg) -> None:
        """A newly taught home posture (already checked, :func:`home_posture_deg`): the next homing ends there."""
        self.homing.home_posture_rad = np.radians(np.asarray(posture_deg, dtype=float))

    # --------------------------------------------------------------- status
    def active(self) -> bool:
        """True while homing, a step or a jog runs (not the cycle's own moves)."""
        with self._lock:
            return self._worker_alive() or self._jog_joint is not None

    def status(self) -> dict[str, Any]:
        """``homed`` and ``joints_deg`` per joint, ``motion`` (idle | homing | jogging | moving),
        ``motion_detail`` (what runs, in words), ``motion_error`` (the last manual motion's
        failure, '' once one succeeds) and ``homing_error`` (the last homing's failure only)."""
        with self._lock:
            self._reap_jog()
            if self._worker_alive():
                kind, detail = self._kind, self._running
                if kind == "homing":
                    detail = _homing_words(detail, self.homing.status.joints)
            elif self._jog_joint is not None:
                kind, detail = "jogging", self._jog_detail
            else:
                kind, detail = "idle", ""
            error, homing_error = self._error, self._homing_error
            jog = {"number": self._jog_number, "joint": self._jog_joint or "",
                   "ended": self._jog_ended if self._jog_joint is None else "",
                   "limit": self.jogger.limit_note}
        states = self.link.states()
        homed = {name: bool(states[name].homed) if name in states else False for name in self.arm.joint_names}
        try:
            positions = self.link.positions_rad()
        except KNOWN_ERRORS:
            pass  # a drive is silent: keep the last reading (the attention list names the drive)
        else:
            self._joints_deg = {name: round(math.degrees(float(q)), 4)
                                for name, q in zip(self.arm.joint_names, positions)}
        return {"homed": homed, "joints_deg": dict(self._joints_deg), "motion": kind,
                "motion_detail": detail, "motion_error": error, "homing_error": homing_error,
                "homing_joints": dict(self.homing.status.joints), "homing_timeout_s": self._homing_timeout_s(),
                "tool_pose": self._tool_pose(), "drives_enabled": _enabled(states), "jog": jog}

    def _tool_pose(self) -> dict[str, float] | None:
        """The pad centre in the world frame (mm, roll/pitch/yaw in deg) at the last joint reading."""
        from cellctl.kinematics.rotations import matrix_to_rpy

        try:
            q = np.radians([self._joints_deg[name] for name in self.arm.joint_names])
            T = self.kin.tool_pose(q, "pad_centre")
        except (KNOWN_ERRORS, ValueError, KeyError):
            return None
        rpy = np.degrees(matrix_to_rpy(T[:3, :3]))
        return {"tool": "pad_centre", "x_mm": round(float(T[0, 3]), 2), "y_mm": round(float(T[1, 3]), 2),
                "z_mm": round(float(T[2, 3]), 2), "roll_deg": round(float(rpy[0]), 2),
                "pitch_deg": round(float(rpy[1]), 2), "yaw_deg": round(float(rpy[2]), 2)}

    def close(self) -> None:
        """Stop what runs (a jog under control, homing or a step by abort) and join the worker."""
        with self._lock:
            self._closed = True
            jogging = self._jog_joint is not None
        if jogging:
            try:
                self.jog_stop()
            except KNOWN_ERRORS as err:
                log.error("jog stop at close failed", error=str(err))
                self.abort()
        if self._worker_alive():
            self.abort()
        worker = self._worker
        if worker is not None:
            worker.join(self._join_timeout_s())
            if worker.is_alive():
                log.error("manual motion worker still running at close", motion=self._running)

    # ------------------------------------------------------------ internals
    def _start_worker(self, kind: str, what: str, body: Callable[[], Any], done: Done) -> None:
        """Called with the lock held, after _refuse_if_busy."""
        if self._closed:
            raise SupervisorError(f"{what} refused: the motion layer is closing")
        self._kind, self._running = kind, what
        self._error = ""  # a new motion: the last one's failure no longer holds
        self._worker = threading.Thread(target=self._work, args=(what, body, done),
                                        name="cellctl-manual-motion", daemon=True)
        log.info("manual motion started", motion=what)
        self._worker.start()

    def _work(self, what: str, body: Callable[[], Any], done: Done) -> None:
        ok, reason = True, ""
        try:
            body()
            if self._aborted.is_set():
                ok, reason = False, f"{what} stopped by an abort before its end"
        except (*KNOWN_ERRORS, ValueError) as err:
            ok, reason = False, _with_recovery(str(err))
        except Exception as err:  # done() must come, whatever broke
            log.error("manual motion crashed", motion=what, error=repr(err))
            ok, reason = False, f"internal error in {what}: {type(err).__name__}: {err}"
        with self._lock:
            self._error = "" if ok else reason
            if self._kind == "homing":
                self._homing_error = "" if ok else reason
            self._kind, self._running = "idle", ""
        (log.info if ok else log.warning)("manual motion finished", motion=what, ok=ok, reason=reason)
        try:
            done(ok, reason)
        except Exception as err:
            log.error("manual motion done callback failed", error=repr(err))

    def _run_homing(self) -> None:
        self.homing.wait(self._homing_timeout_s())

    def _homing_timeout_s(self) -> float:
        # Enable, then the groups one after the other, each as long as its slowest joint.
        by_group: dict[int, float] = {}
        for joint in self.arm.joints:
            by_group[joint.home_sequence] = max(by_group.get(joint.home_sequence, 0.0), joint.home_timeout_s)
        # Then each group's move to the home posture.
        return self.homing.enable_timeout_s + sum(by_group.values()) + self.homing.move_timeout_s() + JOIN_MARGIN_S

    def _join_timeout_s(self) -> float:
        return max(self._homing_timeout_s(), STEP_TIMEOUT_S) + JOIN_MARGIN_S

    def _worker_alive(self) -> bool:
        worker = self._worker
        return worker is not None and worker.is_alive()

    def _refuse_if_busy(self, what: str) -> None:
        """Called with the lock held."""
        if self._worker_alive():
            raise SupervisorError(f"{what} refused: {self._running} is running; wait for it or abort it")
        if self._jog_joint is not None:
            raise SupervisorError(f"{what} refused: the jog of {self._jog_joint} runs; "
                                  "stop it first (cellctl jog stop)")

    def _jog_stopping(self) -> bool:
        jog = self.jogger._jog  # the Jogger's running jog (its deadman sets ``stopping``)
        return jog is not None and bool(jog.stopping)

    def _reap_jog(self) -> None:
        """A jog that ended by itself (deadman, safe range, stream error): collect how. Lock held."""
        if self._jog_joint is None or self.link.stream_running:
            return
        try:
            self.jogger.wait(0.01)
        except MotionError as err:
            self._error = _with_recovery(str(err))
            self._jog_ended = self._error
        else:
            reason = self.jogger.stop_reason
            # The deadman is the normal end of a jog without keep-alives; a safe-range stop is a refusal.
            self._error = reason if reason.startswith("safe range") else ""
        self._end_jog()

    def _end_jog(self) -> None:
        if self._jog_joint is not None:
            reason = self._jog_ended or self.jogger.stop_reason or self.jogger.limit_note or "stopped by jog stop"
            if reason.startswith("no keep-alive"):
                reason = f"the deadman stopped it: {reason}"
            self._jog_ended = reason
            log.info("manual jog ended", joint=self._jog_joint, reason=reason)
        self._jog_joint, self._jog_detail = None, ""

    def _require_enabled(self, what: str) -> None:
        """Refuse ``what`` when a drive is not enabled (after an abort, a stop or at power-up)."""
        off = [name for name, state in self.link.states().items() if state.power_state.name != "OPERATION_ENABLED"]
        if off:
            raise SupervisorError(f"{what} refused: the drives of {', '.join(off)} are not enabled; "
                                  + RESET_HINT)

    def _joint(self, name: str) -> str:
        if name not in self.arm.joint_names:
            raise InputError(f"unknown joint {name!r}; joints are {', '.join(self.arm.joint_names)}")
        return name


def _homing_words(what: str, joints: dict[str, str]) -> str:
    """"homing all joints: S2, E1 at the home posture; S1 searching the home switch; …"."""
    by_step: dict[str, list[str]] = {}
    for name, step in joints.items():
        by_step.setdefault(step, []).append(name)
    steps = "; ".join(f"{', '.join(names)} {step}" for step, names in by_step.items())
    return f"{what}: {steps}" if steps else what


def _real_time_deadman(kin, link):
    """``kin`` for the Jogger with the deadman in real seconds.

    The Jogger times keep-alives on the link's clock, which a simulated plant
    runs at K × real time (``--plant-speed K``); the keep-alives come from an
    operator in real time, so the deadman time is K × ``keepalive_timeout_s``
    on that clock (200 ms of the operator's time at any K).
    """
    speed = float(getattr(getattr(link, "clock", None), "speed", 1.0) or 1.0)
    if speed == 1.0:
        return kin
    from cellctl.kinematics.ik import Pa10Kinematics

    jog = kin.arm.jog.model_copy(update={"keepalive_timeout_s": kin.arm.jog.keepalive_timeout_s * speed})
    return Pa10Kinematics(kin.arm.model_copy(update={"jog": jog}))


# What brings the drives back (Resetting enables them; cellctl.cell.controller).
RESET_HINT = ("`cellctl reset` enables them (after an abort: `cellctl clear`, then `cellctl reset`; "
              "`cellctl status` shows the state)")


def _with_recovery(reason: str) -> str:
    """The link's refusal to stream to drives that are off, with the command that enables them."""
    if "not enabled in CSP mode" in reason and "cellctl reset" not in reason:
        return f"{reason}; {RESET_HINT}"
    return reason


def _enabled(states: dict[str, Any]) -> bool:
    return bool(states) and all(s.power_state.name == "OPERATION_ENABLED" for s in states.values())


def home_posture_deg(cycle, kin, workspace: Workspace, taught: dict[str, float] | None = None) -> tuple[float, ...]:
    """The cell's home posture (deg, S1..W2): the ``home`` posture taught into the site
    file (``taught``, joint -> deg) when there is one, else ``cycle.home_joints_deg``, else
    the observation posture (``cycle.observation_joints_deg``, else the built-in one).

    ConfigError naming the key unless it lies within every joint's soft limits and
    inside the safe volume (homing must end where every jog and the cycle may start)."""
    from cellctl.cell.arm import DEFAULT_OBSERVATION_JOINTS_DEG
    from cellctl.errors import ConfigError

    arm = kin.arm
    key = ("the taught posture 'home' (site file)" if taught
           else "cycle.home_joints_deg" if cycle.home_joints_deg is not None
           else "cycle.observation_joints_deg (the home posture by default)" if cycle.observation_joints_deg is not None
           else "the built-in observation posture (the home posture by default)")
    if taught:
        posture = tuple(float(taught[name]) for name in arm.joint_names)
    else:
        posture = tuple(float(v) for v in (cycle.home_joints_deg or cycle.observation_joints_deg
                                           or DEFAULT_OBSERVATION_JOINTS_DEG))
    for i, name in enumerate(arm.joint_names):
        low, high = math.degrees(arm.lower_rad[i]), math.degrees(arm.upper_rad[i])
        if not low <= posture[i] <= high:
            raise ConfigError(f"{key}: joint {name} at {posture[i]:g} deg is outside its limits "
                              f"[{low:.0f}, {high:.0f}] deg")
    violations = workspace.violations(np.radians(posture))
    if violations:
        raise ConfigError(f"{key}: the home posture is not in the safe range: {violations[0]}")
    return posture


def _finite(value: float, what: str) -> float:
    number = float(value)
    if not math.isfinite(number):
        raise SupervisorError(f"{what} must be a finite number, got {value!r}")
    return number
