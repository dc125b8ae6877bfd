"""The cycle's :class:`~cellctl.supervisor.cycle.Arm` on the motion layer and
the servo link.

Every move is planned first (:mod:`cellctl.motion.trajectory`), checked
against the safe range of 002 (:class:`~cellctl.motion.workspace.Workspace`,
every servo sample) and only then streamed to the drives (CSP setpoints,
``ServoLink.start_stream``).  Poses of the cycle are in the hand frame Σ_H of
the vision contract; the pick pose in the world frame is
``FK(q at the recognition) · T_flange_hand · T_hand_item`` (cloth paper §4):

* observation: Σ_H ``observation_distance_mm`` above a nominal 10 mm cloth at
  the pick station, z_H pointing down (x_H = world x, y_H = −world y);
* move over (move-on-sensing, 001): Σ_H ← Σ_H · Trans(x, y, 0) · Rz(θ), so the
  next recognition sees the item at (0, 0, ·, 0);
* pick: the pad centre on the item's top surface (``press_mm`` into the soft
  cloth), pads turned by θ; approach and lift ``approach_height_mm`` above it,
  straight lines;
* box: the pad centre ``drop_height_mm`` above the box opening, reached from
  a transfer height above the rack.

A move that ends early (quick stop, E-stop, a drive fault) raises: the cycle
marks the item needs_attention and the worker aborts the machine.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from cellctl.config.cell import BoxConfig, CycleConfig
from cellctl.errors import MotionError, ProtocolError, SafetyRangeError
from cellctl.kinematics.ik import Pa10Kinematics
from cellctl.kinematics.rotations import rot_z
from cellctl.logs import get_logger
from cellctl.motion.streaming import start_stream
from cellctl.motion.trajectory import JointTrajectory, plan_joint_move, plan_line_move
from cellctl.motion.workspace import Workspace
from cellctl.supervisor.cycle import Pose

log = get_logger("cell.arm")

# Σ_H looking down at the belt: x_H = world x, y_H = −world y, z_H = −world z.
HAND_DOWN = np.diag([1.0, -1.0, -1.0])
NOMINAL_ITEM_THICKNESS_MM = 10.0


# The seed of the observation posture when cycle.observation_joints_deg is not
# set: elbow up, forearm level, wrist pointing the hand down (E2 = -180 deg).
DEFAULT_OBSERVATION_JOINTS_DEG = (0.0, -26.5, 0.0, -66.2, -180.0, 87.4, 0.0)
# Pads' tilt checked at this many samples of a planned carry; via points halve a
# carry at most this often (up to 2**CARRY_MAX_SPLITS segments).
CARRY_TILT_SAMPLES = 60
CARRY_MAX_SPLITS = 3


def carry_midpoint(T_a: np.ndarray, T_b: np.ndarray) -> np.ndarray:
    """The pad pose half-way between two poses, pads level (HAND_DOWN).

    Half-way around the base axis (mean radius, mean azimuth, mean height), not
    on the straight line: a carry from the belt to the box rack would otherwise
    pass closer to the shoulder than the elbow can fold.  The pads turn by the
    mean of the two headings, the shorter way.

    >>> a, b = np.eye(4), np.eye(4)
    >>> a[:3, :3], b[:3, :3] = HAND_DOWN, HAND_DOWN @ rot_z(math.radians(90))
    >>> a[:3, 3], b[:3, 3] = (-700, 0, 0), (0, 700, 20)
    >>> m = carry_midpoint(a, b)
    >>> np.round(m[:3, 3], 1).tolist(), round(math.degrees(math.atan2(m[1, 0], m[0, 0])), 6)
    ([-495.0, 495.0, 10.0], -45.0)
    >>> bool(np.allclose(m[:3, 2], [0, 0, -1]))
    True
    """
    def heading(T):
        return math.atan2(T[1, 0], T[0, 0])

    def halfway(a: float, b: float) -> float:
        return a + math.atan2(math.sin(b - a), math.cos(b - a)) / 2

    (xa, ya, za), (xb, yb, zb) = T_a[:3, 3], T_b[:3, 3]
    radius = (math.hypot(xa, ya) + math.hypot(xb, yb)) / 2
    azimuth = halfway(math.atan2(ya, xa), math.atan2(yb, xb))
    T = np.eye(4)
    # HAND_DOWN · Rz(ψ) has heading −ψ in the world (y_H = −world y).
    T[:3, :3] = HAND_DOWN @ rot_z(-halfway(heading(T_a), heading(T_b)))
    T[:3, 3] = (radius * math.cos(azimuth), radius * math.sin(azimuth), (za + zb) / 2)
    return T


def translation(x_mm: float, y_mm: float, z_mm: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = (x_mm, y_mm, z_mm)
    return T


def rotation_z(theta_deg: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rot_z(math.radians(theta_deg))
    return T


@dataclass
class ArmTimes:
    """Where the arm adapter's time went (real seconds), for the overhead figure."""

    planning_s: float = 0.0
    motion_s: float = 0.0
    moves: int = 0

    def as_dict(self) -> dict[str, float]:
        return {"planning_s": self.planning_s, "motion_s": self.motion_s, "moves": self.moves}


@dataclass
class PickTarget:
    """The planned pick in the world frame (pad centre), for the records."""

    x_mm: float
    y_mm: float
    z_mm: float
    yaw_deg: float  # heading of the hand's x axis in the world xy plane
    T_pick: np.ndarray = field(repr=False)
    T_approach: np.ndarray = field(repr=False)
    q_approach: np.ndarray = field(repr=False)
    q_pick: np.ndarray = field(repr=False)


class MotionArm:
    """Blocking moves of the PA-10 for :class:`~cellctl.supervisor.cycle.PickCycle`."""

    def __init__(self, link, kin: Pa10Kinematics, cycle: CycleConfig, *, speed_fraction: float = 1.0,
                 press_mm: float = 4.0, transfer_clearance_mm: float = 150.0,
                 settle_tolerance_rad: float = 0.003, settle_timeout_s: float = 2.0,
                 straight_lines: bool = False, protocol_retry_s: float = 5.0,
                 retry_press_mm: float = 5.0, belt_clearance_mm: float = 2.0) -> None:
        self.link = link
        self.kin = kin
        self.arm = kin.arm
        self.cycle = cycle
        self.workspace = Workspace(kin)
        self.speed_fraction = speed_fraction
        self.press_mm = press_mm
        self.transfer_clearance_mm = transfer_clearance_mm
        self.settle_tolerance_rad = settle_tolerance_rad
        self.settle_timeout_s = settle_timeout_s
        # Straight Cartesian lines cost one IK per servo sample (~1.8 s of planning
        # for an 80 mm descent on this machine); the short vertical moves are
        # joint moves between IK end points by default (a few mm off the line).
        self.straight_lines = straight_lines
        self.protocol_retry_s = protocol_retry_s
        self.retry_press_mm = retry_press_mm
        self.belt_clearance_mm = belt_clearance_mm
        self._pick_attempts = 0  # of the item now at the pick station
        self.boxes: dict[str, BoxConfig] = {box.name: box for box in cycle.boxes}
        self.times = ArmTimes()
        self.last_pick: PickTarget | None = None
        self._T_hand_at_recognition: np.ndarray | None = None
        self._q_observation: np.ndarray | None = None

    # -- poses -----------------------------------------------------------------

    def observation_hand_pose(self) -> np.ndarray:
        c = self.cycle
        T = np.eye(4)
        T[:3, :3] = HAND_DOWN
        T[:3, 3] = (c.belt_x_mm, c.pick_station_y_mm,
                    c.belt_surface_z_mm + NOMINAL_ITEM_THICKNESS_MM + c.observation_distance_mm)
        return T

    def observation_joints(self) -> np.ndarray:
        """The observation posture: IK of the observation pose seeded from the
        taught posture ``cycle.observation_joints_deg``, not from wherever the arm
        stands.  The PA-10 is redundant: the seed fixes the branch of its
        self-motion, so the posture, and with it how far the pads tip in the
        carries planned from it, must not depend on where the arm happened to
        stop (docs/carry_tilt.md)."""
        if self._q_observation is None:
            seed = np.radians(self.cycle.observation_joints_deg or DEFAULT_OBSERVATION_JOINTS_DEG)
            self._q_observation = self._ik(self.observation_hand_pose(), "hand", seed, "observation pose")
        return self._q_observation

    def joints(self) -> np.ndarray:
        return np.asarray(self._link_call(self.link.positions_rad), dtype=float)

    def _link_call(self, fn, *args):
        """``fn(*args)``, retried while the link reports a recent malformed line
        (ProtocolError: the bad frame was dropped, the following ones are valid);
        any other error, or garbage for longer than ``protocol_retry_s``, raises."""
        deadline = time.monotonic() + self.protocol_retry_s
        while True:
            try:
                return fn(*args)
            except ProtocolError as err:
                if time.monotonic() > deadline:
                    raise
                log.warning("servo_link_garbage_retry", error=str(err))
                time.sleep(0.05)

    def hand_pose(self) -> np.ndarray:
        return self.kin.tool_pose(self.joints(), "hand")

    def _ik(self, T: np.ndarray, tool: str, near: np.ndarray, what: str) -> np.ndarray:
        started = time.perf_counter()
        try:
            result = self.kin.ik(T, near=near, tool=tool)
        finally:
            self.times.planning_s += time.perf_counter() - started
        if not result.ok:
            where = np.round(T[:3, 3], 1).tolist()
            raise SafetyRangeError(f"refused: {what} at {where} mm is out of reach ({result.reason})")
        return result.joints_rad

    # -- the Arm protocol ----------------------------------------------------

    def begin_item(self) -> None:
        """A new item at the pick station: its pick attempts count from zero."""
        self._pick_attempts = 0

    def move_to_observation(self) -> None:
        q_goal = self.observation_joints()
        q = self.joints()
        if np.max(np.abs(q - q_goal)) > self.settle_tolerance_rad:
            self._run(self._plan_joint(q, q_goal))
        self._T_hand_at_recognition = self.hand_pose()

    def move_over(self, pose: Pose) -> None:
        T_goal = self.hand_pose() @ translation(pose.x_mm, pose.y_mm, 0.0) @ rotation_z(pose.theta_deg)
        q = self.joints()
        q_goal = self._ik(T_goal, "hand", q, "move over the item")
        self._run(self._plan_joint(q, q_goal))
        self._T_hand_at_recognition = self.hand_pose()

    def check_pick(self, pose: Pose) -> None:
        """Plan the pick from the pose just recognised; SafetyRangeError, nothing moved."""
        T_hand = self._T_hand_at_recognition if self._T_hand_at_recognition is not None else self.hand_pose()
        # The stereo depth of a cloth can be off by -6..+9 mm (thick / thin prints,
        # docs/cycle.md): the cups seal only from 3 mm above to 10 mm into the
        # surface, so a retry presses deeper, the next one shallower.  Never below
        # the belt (+ belt_clearance_mm).
        offsets = (0.0, self.retry_press_mm, -0.8 * self.retry_press_mm)
        press = self.press_mm + offsets[self._pick_attempts % len(offsets)]
        self._pick_attempts += 1
        T_pick = T_hand @ translation(pose.x_mm, pose.y_mm, pose.z_mm + press) @ rotation_z(pose.theta_deg)
        floor_z = self.cycle.belt_surface_z_mm + self.belt_clearance_mm
        if T_pick[2, 3] < floor_z:
            T_pick[2, 3] = floor_z
        T_approach = T_pick.copy()
        T_approach[2, 3] += self.cycle.approach_height_mm
        q = self.joints()
        q_approach = self._ik(T_approach, "pad_centre", q, "pick approach")
        to_approach = self._plan_joint(q, q_approach)
        descend = self._plan_line(q_approach, T_pick)
        lift = self._plan_line(descend.end_rad, T_approach)
        x_axis = T_pick[:3, 0]
        self.last_pick = PickTarget(float(T_pick[0, 3]), float(T_pick[1, 3]), float(T_pick[2, 3]),
                                    math.degrees(math.atan2(x_axis[1], x_axis[0])),
                                    T_pick, T_approach, q_approach, descend.end_rad)
        self._planned = (to_approach, descend, lift)

    def approach_and_descend(self, pose: Pose) -> None:
        if self.last_pick is None:
            raise MotionError("approach_and_descend without check_pick")
        to_approach, descend, _ = self._planned
        q = self.joints()
        if np.max(np.abs(q - to_approach.start_rad)) > self.arm.start_tolerance_rad:
            to_approach = self._plan_joint(q, self.last_pick.q_approach)
        self._run(to_approach)
        self._run(descend)

    def lift(self) -> None:
        if self.last_pick is None:
            raise MotionError("lift without a pick")
        q = self.joints()
        self._run(self._plan_line(q, self.last_pick.T_approach))

    def move_to_box(self, box: str) -> None:
        try:
            target = self.boxes[box]
        except KeyError:
            raise MotionError(f"box {box!r} is not in cycle.boxes ({', '.join(self.boxes) or 'none configured'})") from None
        self._pick_attempts = 0
        for trajectory in self.plan_to_box(self.joints(), target):
            self._run(trajectory)

    def plan_to_box(self, q_start, target: BoxConfig) -> list[JointTrajectory]:
        """The carry from ``q_start`` (the lift) to ``drop_height_mm`` above the
        opening of ``target``, via the transfer height, pads level throughout
        (:meth:`plan_carry`); nothing moves."""
        T_drop = np.eye(4)
        T_drop[:3, :3] = HAND_DOWN
        T_drop[:3, 3] = (target.x_mm, target.y_mm, target.z_mm + self.cycle.drop_height_mm)
        T_above = T_drop.copy()
        T_above[2, 3] += self.transfer_clearance_mm
        to_above = self.plan_carry(np.asarray(q_start, dtype=float), T_above, f"above box {target.name}")
        if self.straight_lines:
            return to_above + [self._plan_line(to_above[-1].end_rad, T_drop)]
        return to_above + self.plan_carry(to_above[-1].end_rad, T_drop, f"into box {target.name}")

    def tilt_deg(self, trajectory: JointTrajectory) -> float:
        """Largest angle (deg) between the pads' axis and the vertical along ``trajectory``."""
        positions = trajectory.positions_rad
        step = max(1, len(positions) // CARRY_TILT_SAMPLES)
        worst = 0.0
        for q in list(positions[::step]) + [positions[-1]]:
            down = -self.kin.tool_pose(q, "pad_centre")[2, 2]
            worst = max(worst, math.degrees(math.acos(max(-1.0, min(1.0, down)))))
        return worst

    def plan_carry(self, q_start, T_goal: np.ndarray, what: str, depth: int = 0) -> list[JointTrajectory]:
        """Joint moves from ``q_start`` to the level pad pose ``T_goal`` that keep the
        pads within ``cycle.max_carry_tilt_deg`` of level.

        A joint move between two level poses is not level in between: from some
        configurations of the redundant arm (the elbow's self-motion, a wrist that
        turns the other way) the pads can tip by 30-60 degrees half-way, and a
        held cloth peels off the cups.  Of the goal configurations from several
        IK seeds the least tilting one is taken; if it still tips too far, the
        carry goes through a level via point (:func:`carry_midpoint`), halving
        again up to ``CARRY_MAX_SPLITS`` times (a short stop at each), when that
        tilts less.  What stays above the limit is logged
        (``carry_tilt_above_limit``), not refused: the item is already held.
        """
        limit = self.cycle.max_carry_tilt_deg
        q_start = np.asarray(q_start, dtype=float)
        seeds = [q_start] + ([self._q_observation] if self._q_observation is not None else []) + [None]
        best: tuple[float, JointTrajectory] | None = None
        refusal: SafetyRangeError | None = None
        for seed in seeds:
            try:
                q_goal = self._ik(T_goal, "pad_centre", seed, what)
                trajectory = self._plan_joint(q_start, q_goal)
            except SafetyRangeError as err:
                refusal = refusal or err
                continue
            tilt = self.tilt_deg(trajectory)
            if best is None or tilt < best[0]:
                best = (tilt, trajectory)
            if tilt <= limit:
                break
        if best is None:
            raise refusal if refusal is not None else SafetyRangeError(f"refused: no plan for {what}")
        tilt, trajectory = best
        if tilt <= limit:
            return [trajectory]
        if depth < CARRY_MAX_SPLITS:
            T_mid = carry_midpoint(self.kin.tool_pose(q_start, "pad_centre"), T_goal)
            try:
                first = self.plan_carry(q_start, T_mid, f"{what} (via point)", depth + 1)
                split = first + self.plan_carry(first[-1].end_rad, T_goal, what, depth + 1)
            except SafetyRangeError as err:  # the via point is out of reach: keep the direct move
                log.info("carry_via_point_refused", what=what, error=str(err))
            else:
                split_tilt = max(self.tilt_deg(t) for t in split)
                if split_tilt < tilt:
                    return split
        if depth == 0:
            log.warning("carry_tilt_above_limit", what=what, tilt_deg=round(tilt, 1), limit_deg=limit)
        return [trajectory]

    # -- planning and streaming ------------------------------------------------

    def _plan_joint(self, q_start, q_goal) -> JointTrajectory:
        started = time.perf_counter()
        try:
            trajectory = plan_joint_move(self.arm, q_start, q_goal, speed_fraction=self.speed_fraction)
            self.workspace.check_trajectory(trajectory)
            return trajectory
        finally:
            self.times.planning_s += time.perf_counter() - started

    def _plan_line(self, q_start, T_goal) -> JointTrajectory:
        if not self.straight_lines:
            q_goal = self._ik(T_goal, "pad_centre", np.asarray(q_start, dtype=float), "short move")
            return self._plan_joint(q_start, q_goal)
        started = time.perf_counter()
        try:
            trajectory = plan_line_move(self.kin, q_start, T_goal, tool="pad_centre", speed_fraction=self.speed_fraction)
            self.workspace.check_trajectory(trajectory)
            return trajectory
        finally:
            self.times.planning_s += time.perf_counter() - started

    def _run(self, trajectory: JointTrajectory) -> None:
        """Stream ``trajectory`` and wait for it; raise if it did not end where planned."""
        if trajectory.count < 2 or np.max(np.abs(trajectory.end_rad - trajectory.start_rad)) < 1e-9:
            return
        started = time.perf_counter()
        sent_end = [False]
        duration_s = trajectory.duration_s
        # Trajectory time advances by at most two servo periods per cycle: after a
        # stalled cycle (a loaded machine) the move slows down instead of jumping
        # ahead, which the drive would see as a following error (0x8611).
        max_step_s = 2.0 * trajectory.period_s
        clock = {"tau": 0.0, "last": 0.0}

        def source(_cycle: int, t_s: float):
            if sent_end[0]:
                raise StopIteration
            clock["tau"] += min(max(0.0, t_s - clock["last"]), max_step_s)
            clock["last"] = t_s
            if clock["tau"] >= duration_s:
                sent_end[0] = True
            return trajectory.sample(clock["tau"])

        speed = max(1e-6, float(getattr(self.link.clock, "speed", 1.0)))
        self._link_call(start_stream, self.link, source)
        try:
            finished = self.link.wait_stream(3 * duration_s / speed + 10.0)
        finally:
            if self.link.stream_running:
                self.link.stop_stream()
        self.times.moves += 1
        try:
            if not finished:
                raise MotionError(f"{trajectory.kind} move of {duration_s:.2f} s not finished in time")
            if self.link.stream_error is not None:
                raise MotionError(f"{trajectory.kind} move stopped: {self.link.stream_error}") from self.link.stream_error
            # The link sends whole encoder counts: compare within a few counts.
            if not sent_end[0] or np.max(np.abs(self.link.setpoints_rad() - trajectory.end_rad)) > 1e-4:
                raise MotionError(f"{trajectory.kind} move interrupted (quick stop) before its end")
            self._settle(trajectory.end_rad)
        finally:
            self.times.motion_s += time.perf_counter() - started

    def _settle(self, q_end: np.ndarray) -> None:
        deadline = time.monotonic() + self.settle_timeout_s
        while True:
            error = float(np.max(np.abs(self.joints() - q_end)))
            if error <= self.settle_tolerance_rad:
                return
            if time.monotonic() > deadline:
                raise MotionError(f"arm did not settle: {math.degrees(error):.2f} deg from the move's end")
            time.sleep(0.002)
