"""Manual jogging: joint and Cartesian (world or hand frame), continuous and
incremental, at reduced speed.

* Reduced speed (ISO 10218-1, 5.6): no watched tool point (pad centre, hand
  origin, flange) faster than ``jog.manual_tool_speed_max_mm_s`` (250 mm/s).
* Continuous jogs run as a setpoint source in the servo link's cycle: a
  jerk-limited velocity tracker per joint follows the commanded velocity.
  Without a :meth:`Jogger.keepalive` within ``jog.keepalive_timeout_s``
  (200 ms, link clock) the command drops to zero and the arm decelerates
  under control (the deadman) and the stream ends.
* Soft limits apply to homed joints only (an unhomed joint may be jogged off
  its hard stop, slowly); an unhomed joint is held inside the drive's setpoint
  range instead (``ServoConfig.joints`` ``min_rad``/``max_rad``: the link
  refuses a setpoint outside it and would abort the motion half-way).  A step
  beyond either is refused before anything moves (:meth:`Jogger.check_step_joint`,
  in degrees).  Cartesian jogs need every joint homed.  The safe
  range is checked ahead of the motion (the point the arm would reach in
  ``LOOKAHEAD_S`` at the commanded speed): a jog toward a keep-out box or out
  of the safe volume stops before it, with the reason in :attr:`Jogger.stop_reason`.
* Incremental jogs are planned moves (joint or straight line), checked and
  streamed by :class:`~cellctl.motion.streaming.MotionExecutor`.
"""

from __future__ import annotations

import math
import threading

import numpy as np

from cellctl.errors import MotionError, SafetyRangeError, SupervisorError
from cellctl.kinematics.fk import DHChain
from cellctl.logs import get_logger
from cellctl.motion.streaming import MAX_ADVANCE_PERIODS, MotionExecutor, start_stream, stream_failure
from cellctl.motion.trajectory import plan_joint_move, plan_line_move

LOOKAHEAD_S = 0.3
WATCHED_TOOLS = ("flange", "hand", "pad_centre")


def tool_speeds_mm_s(kin, q, q_dot) -> float:
    """The fastest watched tool point's speed for joint velocity ``q_dot``."""
    F = kin.chain.frames(q)
    fastest = 0.0
    for tool in WATCHED_TOOLS:
        offset = F[-1, :3, :3] @ kin.tool_matrix(tool)[:3, 3]
        J = DHChain.jacobian_from_frames(F, offset)
        fastest = max(fastest, float(np.linalg.norm(J[:3] @ q_dot)))
    return fastest


class _ContinuousJog:
    """Setpoint source: q integrates a jerk-limited tracking of the commanded velocity."""

    def __init__(self, jogger: "Jogger", q0: np.ndarray, homed: np.ndarray) -> None:
        self.jogger = jogger
        self.kin = jogger.kin
        arm = self.kin.arm
        self.q = q0.copy()
        self.v = np.zeros(7)
        self.a = np.zeros(7)
        self.A = arm.max_acceleration_rad_s2
        self.J = arm.max_jerk_rad_s3
        self.homed = homed
        self.last_t = 0.0
        self.lock = threading.Lock()
        self.mode = "joint"
        self.joint_velocity = np.zeros(7)
        self.twist = np.zeros(6)
        self.frame = "world"
        self.tool = "pad_centre"
        self.stopping = False
        self.last_keepalive = jogger.link.clock.now()

    # --- commanded velocity, in the cycle thread -------------------------
    def _desired(self) -> np.ndarray:
        kin, arm = self.kin, self.kin.arm
        with self.lock:
            mode, joint_velocity, twist, frame, tool = self.mode, self.joint_velocity.copy(), self.twist.copy(), self.frame, self.tool
        if mode == "joint":
            v = joint_velocity
        else:
            F = kin.chain.frames(self.q)
            R = F[-1, :3, :3]
            offset = R @ kin.tool_matrix(tool)[:3, 3]
            if frame == "hand":  # twist given in Σ_H: rotate into the world frame
                R_hand = R @ kin.tool_matrix("hand")[:3, :3]
                twist = np.concatenate([R_hand @ twist[:3], R_hand @ twist[3:]])
            J = DHChain.jacobian_from_frames(F, offset)
            # Damped least squares: stays bounded next to a singularity.
            damping = 1e-2 * np.eye(6)
            W = np.diag([1, 1, 1, 500.0, 500.0, 500.0])
            Jw, tw = W @ J, W @ twist
            v = Jw.T @ np.linalg.solve(Jw @ Jw.T + damping * 100.0, tw)
        # Each joint within its jog speed, then the tool points within 250 mm/s.
        limit = arm.max_speed_rad_s * arm.jog.joint_speed_fraction
        scale = float(np.max(np.abs(v) / limit)) if np.any(v) else 0.0
        if scale > 1.0:
            v = v / scale
        speed = tool_speeds_mm_s(kin, self.q, v) if np.any(v) else 0.0
        clamp = arm.jog.manual_tool_speed_max_mm_s * 0.98
        if speed > clamp:
            v = v * (clamp / speed)
        # Soft limits (homed joints; the drive's range for unhomed ones): slow down to stop at the limit.
        lower, upper = self.jogger.limits_rad(self.homed)
        to_upper = np.maximum(upper - self.q, 0.0)
        to_lower = np.maximum(self.q - lower, 0.0)
        reach_up = np.sqrt(2 * self.A * 0.5 * to_upper)
        reach_down = np.sqrt(2 * self.A * 0.5 * to_lower)
        wanted = v
        v = np.clip(v, -reach_down, reach_up)
        held = (np.abs(wanted) > 1e-9) & (np.abs(v) < 1e-6)
        if np.any(held):
            j = int(np.argmax(held))
            self.jogger.limit_note = (f"{arm.joint_names[j]} stopped at its limit "
                                      f"({math.degrees(float(self.q[j])):.2f} deg, limit "
                                      f"{math.degrees(float(upper[j] if wanted[j] > 0 else lower[j])):.2f} deg)")
        # Safe range ahead of the motion.
        if np.any(v) and self.jogger.workspace is not None:
            problems = self.jogger.workspace.violations(self.q + v * LOOKAHEAD_S)
            if problems:
                self.jogger.stop_reason = "safe range: " + problems[0]
                v = np.zeros(7)
        return v

    def __call__(self, cycle_index: int, t_s: float):
        # As in streaming: a late cycle stretches the jog instead of jumping the setpoint.
        period = self.kin.arm.servo_period_s
        dt = min(max(t_s - self.last_t, 1e-6), MAX_ADVANCE_PERIODS * period) if cycle_index > 0 else period
        self.last_t = t_s
        now = self.jogger.link.clock.now()
        if now - self.last_keepalive > self.kin.arm.jog.keepalive_timeout_s and not self.stopping:
            self.stopping = True
            self.jogger.stop_reason = self.jogger.stop_reason or "no keep-alive within the deadman time"
        target = np.zeros(7) if self.stopping else self._desired()
        # Jerk-limited tracking: the acceleration aims at what still lets it
        # reach the target speed without overshoot (a = √(2·J·|Δv|)).
        dv = target - self.v
        a_aim = np.sign(dv) * np.minimum(self.A, np.sqrt(2 * self.J * np.abs(dv)))
        a_new = self.a + np.clip(a_aim - self.a, -self.J * dt, self.J * dt)
        v_new = self.v + 0.5 * (self.a + a_new) * dt
        # Landing on (or stepping past) the target speed: take it exactly, no overshoot.
        settled = ((np.abs(dv) < self.J * dt * dt) & (np.abs(a_new) <= self.J * dt)) | (
            np.sign(target - v_new) * np.sign(dv) < 0)
        v_new = np.where(settled, target, v_new)
        a_new = np.where(settled, 0.0, a_new)
        self.q = self.q + 0.5 * (self.v + v_new) * dt
        self.v, self.a = v_new, a_new
        if self.stopping and not np.any(self.v) and not np.any(self.a):
            raise StopIteration
        return self.q.copy()


class Jogger:
    """Jogging through a ServoLink; see the module docstring."""

    def __init__(self, link, kin, workspace=None, homing=None) -> None:
        self.link = link
        self.kin = kin
        self.arm = kin.arm
        self.workspace = workspace
        self.homing = homing
        self.stop_reason = ""
        #: Set when a continuous jog is held at a joint limit (the arm stands while keep-alives come).
        self.limit_note = ""
        self._drive_range: tuple[np.ndarray, np.ndarray] | None = None  # the link's setpoint range per joint
        self._jog: _ContinuousJog | None = None
        self.log = get_logger("jog")

    def limits_rad(self, homed=None) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) per joint: the arm's soft limits for a homed joint, the drive's
        setpoint range for an unhomed one (without a link configuration: the soft limits)."""
        homed = self._homed() if homed is None else np.asarray(homed, bool)
        if self._drive_range is None:  # once: the continuous jog asks every servo cycle
            lower, upper = self.arm.lower_rad.copy(), self.arm.upper_rad.copy()
            joints = getattr(getattr(self.link, "config", None), "joints", None)
            by_name = {j.name: j for j in joints or ()}
            for i, name in enumerate(self.arm.joint_names):
                if name in by_name:
                    lower[i], upper[i] = by_name[name].min_rad, by_name[name].max_rad
            self._drive_range = (lower, upper)
        soft_lower, soft_upper = self.arm.lower_rad, self.arm.upper_rad
        return (np.where(homed, soft_lower, self._drive_range[0]), np.where(homed, soft_upper, self._drive_range[1]))

    def check_step_joint(self, joint: str, step_rad: float) -> np.ndarray:
        """The goal of a step of ``joint`` by ``step_rad``; SafetyRangeError (in degrees) before
        any motion when it lies beyond the joint's limit (soft limit if homed, the drive's range if not)."""
        i = self.arm.joint_index(joint)
        homed = self._homed()
        q0 = self.link.positions_rad()
        goal = q0.copy()
        goal[i] += step_rad
        lower, upper = self.limits_rad(homed)
        if not lower[i] <= goal[i] <= upper[i]:
            which = "its soft limit" if homed[i] else "the drive's range (the joint is not homed)"
            room = (upper[i] - q0[i]) if step_rad > 0 else (lower[i] - q0[i])
            raise SafetyRangeError(
                f"refused: joint {joint} would end at {math.degrees(goal[i]):.2f} deg, beyond {which} "
                f"[{math.degrees(lower[i]):.0f}, {math.degrees(upper[i]):.0f}] deg; it is at "
                f"{math.degrees(q0[i]):.2f} deg, at most {math.degrees(room):+.2f} deg that way; nothing moved")
        return goal

    def check_jog_joint(self, joint: str, direction: float) -> None:
        """SafetyRangeError before a continuous jog of ``joint`` toward ``direction`` (its sign) when
        the joint already stands at its limit that way, or (every joint homed) a small move that way
        leaves the safe range from a posture inside it."""
        if direction == 0:
            return
        i = self.arm.joint_index(joint)
        homed = self._homed()
        q = self.link.positions_rad()
        lower, upper = self.limits_rad(homed)
        margin = math.radians(0.05)
        if (direction > 0 and q[i] >= upper[i] - margin) or (direction < 0 and q[i] <= lower[i] + margin):
            limit = upper[i] if direction > 0 else lower[i]
            raise SafetyRangeError(f"refused: joint {joint} stands at its limit ({math.degrees(q[i]):.2f} deg, "
                                   f"limit {math.degrees(limit):.2f} deg); jog the other way")
        if self.workspace is not None and np.all(homed):
            ahead = q.copy()
            ahead[i] += math.copysign(math.radians(1.0), direction)
            problems = self.workspace.violations(ahead)
            if problems and not self.workspace.violations(q):
                raise SafetyRangeError(f"refused: a jog of {joint} {'+' if direction > 0 else '-'} "
                                       f"{problems[0]}; nothing moved")

    def _homed(self) -> np.ndarray:
        states = self.link.states()
        return np.array([states[name].homed for name in self.arm.joint_names])

    def _refuse_while_homing(self) -> None:
        if self.homing is not None and self.homing.active:
            raise SupervisorError("cannot jog while homing")

    # ------------------------------------------------------------ continuous
    def _start_continuous(self) -> _ContinuousJog:
        self._refuse_while_homing()
        if self._jog is not None and self.link.stream_running:
            return self._jog
        self.stop_reason = ""
        self.limit_note = ""
        jog = _ContinuousJog(self, self.link.positions_rad(), self._homed())
        start_stream(self.link, jog, following_error_max_rad=self.arm.following_error_max_rad, interactive=True)
        self._jog = jog
        return jog

    def jog_joint(self, joint: str, fraction: float) -> None:
        """Continuous joint jog at ``fraction`` (−1..1) of the joint's jog speed."""
        if not -1.0 <= fraction <= 1.0:
            raise MotionError(f"jog speed fraction must be in [-1, 1], got {fraction}")
        i = self.arm.joint_index(joint)
        jog = self._start_continuous()
        with jog.lock:
            jog.mode = "joint"
            jog.joint_velocity = np.zeros(7)
            jog.joint_velocity[i] = fraction * self.arm.max_speed_rad_s[i] * self.arm.jog.joint_speed_fraction
        self.keepalive()

    def jog_cartesian(self, linear_mm_s=(0.0, 0.0, 0.0), angular_rad_s=(0.0, 0.0, 0.0), *, frame: str = "world",
                      tool: str = "pad_centre") -> None:
        """Continuous Cartesian jog of ``tool`` in the ``world`` or ``hand`` frame."""
        if frame not in ("world", "hand"):
            raise MotionError(f"jog frame must be 'world' or 'hand', got {frame!r}")
        self.kin.tool_matrix(tool)
        if not np.all(self._homed()):
            raise SupervisorError("Cartesian jogging needs every joint homed")
        jog = self._start_continuous()
        with jog.lock:
            jog.mode, jog.frame, jog.tool = "cartesian", frame, tool
            jog.twist = np.concatenate([np.asarray(linear_mm_s, float), np.asarray(angular_rad_s, float)])
        self.keepalive()

    def keepalive(self) -> None:
        if self._jog is not None:
            self._jog.last_keepalive = self.link.clock.now()

    def stop(self, timeout_s: float = 3.0) -> None:
        """Controlled stop of a continuous jog; returns once the arm is at rest."""
        jog = self._jog
        if jog is None:
            return
        jog.stopping = True
        self.wait(timeout_s)

    def wait(self, timeout_s: float) -> None:
        """Wait for the continuous jog to end (deadman or stop)."""
        if self._jog is None:
            return
        if not self.link.wait_stream(timeout_s):
            self.link.stop_stream()
            raise MotionError(f"jog did not come to rest within {timeout_s} s")
        self._jog = None
        if self.link.stream_error is not None:
            raise MotionError(f"jog aborted: {stream_failure(self.link.stream_error)}") from self.link.stream_error

    @property
    def jogging(self) -> bool:
        return self._jog is not None and self.link.stream_running

    # ----------------------------------------------------------- incremental
    def _manual_speed(self, plan):
        """Plan at full jog speed, then slow the plan until no tool point exceeds 250 mm/s."""
        fraction = self.arm.jog.joint_speed_fraction
        for _ in range(4):
            move = plan(fraction)
            velocities = np.gradient(move.positions_rad, move.period_s, axis=0)
            fastest = max((tool_speeds_mm_s(self.kin, q, v) for q, v in zip(move.positions_rad, velocities)), default=0)
            if fastest <= self.arm.jog.manual_tool_speed_max_mm_s:
                return move
            fraction *= 0.97 * self.arm.jog.manual_tool_speed_max_mm_s / fastest
        return move

    def step_joint(self, joint: str, step_rad: float, timeout_s: float = 30.0):
        """Move one joint by ``step_rad``; refused beyond its soft limit (when homed)."""
        self._refuse_while_homing()
        q0 = self.link.positions_rad()
        goal = self.check_step_joint(joint, step_rad)
        homed = self._homed()
        move = self._manual_speed(lambda f: plan_joint_move(self.arm, q0, goal, speed_fraction=f,
                                                            position_limits=False))
        # Soft limits and the safe range need a valid position: homed joints only / all homed.
        executor = MotionExecutor(self.link, self.arm, self.workspace if np.all(homed) else None,
                                  require_homed=False, soft_limits=homed)
        return executor.run(move, timeout_s)

    def step_cartesian(self, translation_mm=(0.0, 0.0, 0.0), rotation_rad=(0.0, 0.0, 0.0), *, frame: str = "world",
                       tool: str = "pad_centre", timeout_s: float = 30.0):
        """Move ``tool`` by a translation (mm) and a rotation vector (rad) in ``frame``."""
        self._refuse_while_homing()
        if frame not in ("world", "hand"):
            raise MotionError(f"jog frame must be 'world' or 'hand', got {frame!r}")
        if not np.all(self._homed()):
            raise SupervisorError("Cartesian jogging needs every joint homed")
        from cellctl.kinematics.rotations import matrix_from_rotation_vector

        q0 = self.link.positions_rad()
        T0 = self.kin.tool_pose(q0, tool)
        R_frame = np.eye(3) if frame == "world" else (self.kin.fk(q0) @ self.kin.tool_matrix("hand"))[:3, :3]
        T1 = T0.copy()
        T1[:3, 3] += R_frame @ np.asarray(translation_mm, float)
        T1[:3, :3] = matrix_from_rotation_vector(R_frame @ np.asarray(rotation_rad, float)) @ T0[:3, :3]
        move = self._manual_speed(lambda f: plan_line_move(self.kin, q0, T1, tool=tool, speed_fraction=f))
        return MotionExecutor(self.link, self.arm, self.workspace).run(move, timeout_s)
