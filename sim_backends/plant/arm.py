"""The PA-10's seven joints as a plant component (true angles, drives' motors).

Each joint is driven by its simulated CiA 402 drive through a small set of
inputs: a mode (off/brake, position, quick stop, homing search), a target in
the joint's TRUE angle and a velocity feed-forward.  The joint follows its
target with a first-order lag (time constant ``time_constant_s``) plus the
feed-forward, limited in velocity and acceleration (and slowed to the speed
from which it can still stop, so a step target does not overshoot).  The plant latches drive
faults itself: following error beyond the window (0x8611) and a position past
the hard stop (0x8612).  Brakes hold a joint that is not powered.

The encoder of a joint reads ``true - encoder_zero_rad``; homing sets
``encoder_zero_rad``; drive power loss forgets it (``homed`` False).

Safety counting, independent of the controller: a target that
moves while the E-stop chain is open (in :meth:`Arm.set_target`), and a
commanded position outside the safe volume.  For the latter the whole CSP
target vector (true angles, homed or not) goes through the workspace check of
the cell's ArmConfig (:class:`cellctl.motion.workspace.Workspace`: elbow,
wrist, flange, hand origin and pad centre inside the safe box and outside
every keep-out box) at most every ``SAFE_VOLUME_CHECK_PERIOD_S`` of plant time
and only after a target changed; entering the outside state counts one event.

Forward kinematics: ``cellctl.kinematics`` (DHChain of the default
ArmConfig) when it imports; otherwise a minimal standard-DH chain with the
PA-10 numbers of the cell (d = 315, 0, 450, 0, 500, 0, 80 mm; a = 0;
α = -90, 90, -90, 90, -90, 90, 0 degrees).  World = base frame (the arm
stands at the world origin).

>>> from sim_backends.plant import Plant
>>> plant = Plant(); arm = plant.add("arm", Arm())
>>> round(float(arm.flange_pose_world()[2, 3]), 1)   # straight up: 315 + 450 + 500 + 80
1345.0
>>> arm.pad_positions_world().shape
(4, 3)
"""

from __future__ import annotations

import math

import numpy as np

from drivers.servo import cia402
from drivers.servo.config import ServoConfig

MODE_OFF = 0  # brake engaged, joint holds
MODE_POSITION = 1  # follow target (CSP or IP: the drive ramps to it over 0x60C2)
MODE_QUICK_STOP = 2  # decelerate to standstill on the quick stop ramp
MODE_HOMING = 3  # move at homing_velocity_rad_s (search for the home switch)
# The home switch of every joint, in true angle.  The drive samples it in its
# own fast loop, so a searching joint stops on the switch edge in the plant's
# step, however late the drive's tick (in the servo thread) reports it.
HOME_SWITCH_RAD = 0.0

DH_D_MM = np.array([315.0, 0.0, 450.0, 0.0, 500.0, 0.0, 80.0])
DH_A_MM = np.zeros(7)
DH_ALPHA_RAD = np.radians([-90.0, 90.0, -90.0, 90.0, -90.0, 90.0, 0.0])
PAD_CENTRE_MM = 180.0  # along flange z
PAD_HALF_SIDE_MM = 40.0  # pads at the corners of an 80 mm square
# One FK of the target vector plus the box tests costs ~0.05 ms (two arm
# steps): 50 checks per plant second add under 20 % to the arm's stepping
# while it moves (none while it stands), and a trajectory into a keep-out box
# stays there far longer than 20 ms.
SAFE_VOLUME_CHECK_PERIOD_S = 0.02


def dh_transform(theta: float, d: float, a: float, alpha: float) -> np.ndarray:
    """Standard DH: Rot_z(θ) · Trans_z(d) · Trans_x(a) · Rot_x(α)."""
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


try:  # the kinematics engineer's chain, with the cell's default arm table
    from cellctl.kinematics import ArmConfig, DHChain

    _CHAIN = DHChain.from_config(ArmConfig())
except Exception:  # pragma: no cover - only while cellctl.kinematics is absent or broken
    _CHAIN = None


def forward_kinematics(q_rad) -> np.ndarray:
    """Flange pose in the base (= world) frame, mm."""
    if _CHAIN is not None:
        return _CHAIN.fk(np.asarray(q_rad, dtype=float))
    return minimal_forward_kinematics(q_rad)


def minimal_forward_kinematics(q_rad) -> np.ndarray:
    """The fallback chain (standard DH, the numbers above)."""
    pose = np.eye(4)
    for i, theta in enumerate(q_rad):
        pose = pose @ dh_transform(float(theta), DH_D_MM[i], DH_A_MM[i], DH_ALPHA_RAD[i])
    return pose


def _workspace(arm_config):
    """The workspace check of ``arm_config`` (the safe volume the plant counts against)."""
    from cellctl.kinematics.ik import Pa10Kinematics
    from cellctl.motion.workspace import Workspace

    return Workspace(Pa10Kinematics(arm_config))


def estop_open(plant) -> bool:
    """The E-stop chain is open: the safety input, or an injected ``estop`` fault."""
    return not plant.safety.estop_healthy or plant.faults.active("estop") is not None


class Arm:
    """Seven joints; all arrays are indexed S1..W2.  Call under ``plant.lock``."""

    def __init__(
        self,
        config: ServoConfig | None = None,
        *,
        initial_rad=None,
        time_constant_s: float = 0.01,
        acceleration_rad_s2=None,
        hard_stop_margin_rad: float = math.radians(3.0),
        power_up_encoder_zero_rad=None,
        velocity_headroom: float = 1.5,
        arm_config=None,
    ) -> None:
        """``arm_config``: the cell's :class:`cellctl.kinematics.config.ArmConfig`
        whose workspace is the safe volume (None: the built-in defaults)."""
        joints = (config or ServoConfig()).joints
        self.names = [j.name for j in joints]
        n = len(joints)
        self.min_rad = np.array([j.min_rad for j in joints]) - hard_stop_margin_rad
        self.max_rad = np.array([j.max_rad for j in joints]) + hard_stop_margin_rad
        # The motors can go faster than the rated speed the trajectories use
        # (max_velocity_rad_s): headroom to catch up a lag at full speed.
        self.max_velocity_rad_s = np.array([j.max_velocity_rad_s for j in joints]) * velocity_headroom
        self.acceleration_rad_s2 = (
            np.asarray(acceleration_rad_s2, dtype=float) if acceleration_rad_s2 is not None
            else self.max_velocity_rad_s * 5.0  # full speed in 0.2 s
        )
        self.quick_stop_deceleration_rad_s2 = self.acceleration_rad_s2 * 2.0
        self.time_constant_s = time_constant_s
        self.position_rad = np.zeros(n) if initial_rad is None else np.array(initial_rad, dtype=float)
        self.velocity_rad_s = np.zeros(n)
        self.target_rad = self.position_rad.copy()  # true angle, the last CSP target
        # Linear interpolation of the position demand from the previous target
        # to the new one over one interpolation period (what a CSP drive does
        # between two SYNCs); after that the demand holds at the target.
        self.ramp_from_rad = self.position_rad.copy()
        self.ramp_start_s = np.zeros(n)
        self.ramp_duration_s = np.full(n, 0.004)
        self.demand_rad = self.position_rad.copy()
        # The demand's velocity, low-pass filtered: between ramps (a late SYNC)
        # it is 0, in the next ramp above the mean; the drive's velocity loop
        # sees the mean (time constant feed_forward_filter_s).
        self.feed_forward_rad_s = np.zeros(n)
        self.feed_forward_filter_s = 0.008
        self.homing_velocity_rad_s = np.zeros(n)
        self.mode = np.full(n, MODE_OFF)
        self.following_window_rad = np.full(n, 0.05)
        self.fault_code = np.zeros(n, dtype=int)  # latched by the plant, cleared by the drive's fault reset
        self.following_error_faults = 0  # 0x8611 latched by the plant's own check (not injected faults)
        self.power = True
        self.homed = np.zeros(n, dtype=bool)
        self._power_up_zero = (
            np.zeros(n) if power_up_encoder_zero_rad is None else np.array(power_up_encoder_zero_rad, dtype=float)
        )
        self.encoder_zero_rad = self._power_up_zero.copy()
        self.workspace = _workspace(arm_config)
        volume = self.workspace.config
        self._safe_min_mm = np.array(volume.safe_volume.min_mm, dtype=float)
        self._safe_max_mm = np.array(volume.safe_volume.max_mm, dtype=float)
        self._keep_out_min_mm = np.array([b.min_mm for b in volume.keep_out], dtype=float).reshape(-1, 3)
        self._keep_out_max_mm = np.array([b.max_mm for b in volume.keep_out], dtype=float).reshape(-1, 3)
        self.outside_safe_volume = False  # the result of the last check
        self.safe_volume_checks = 0
        self._target_changed = False
        self._last_check_s = -math.inf

    # -------------------------------------------------------------- drive side
    @property
    def brake_engaged(self) -> np.ndarray:
        return (self.mode == MODE_OFF) | (not self.power)

    def measured_rad(self) -> np.ndarray:
        """What the encoders read (joint angle minus the encoder zero)."""
        return self.position_rad - self.encoder_zero_rad

    def set_power(self, on: bool) -> None:
        """Drive power; losing it forgets the encoder zero (position not valid)."""
        if self.power and not on:
            self.mode[:] = MODE_OFF
            self.velocity_rad_s[:] = 0.0
            self.homed[:] = False
            self.encoder_zero_rad = self._power_up_zero.copy()
        self.power = on

    def set_home(self, joint: int, measured_rad_now: float) -> None:
        """Homing done: the encoder reads ``measured_rad_now`` at the present angle."""
        self.encoder_zero_rad[joint] = self.position_rad[joint] - measured_rad_now
        self.homed[joint] = True

    # ------------------------------------------------------------------- step
    def set_target(self, joint: int, target_rad: float, interpolation_period_s: float, plant) -> None:
        """A drive's new CSP target (true angle), reached by a linear ramp over
        ``interpolation_period_s`` (0x60C2).  The plant counts, on its own,
        every target that moves while the E-stop chain is open."""
        if target_rad != self.target_rad[joint] and estop_open(plant):
            plant.safety_counters.motion_while_estop_open += 1
            plant.safety_counters.record(f"t={plant.time_s:.3f}s: {self.names[joint]} target moved with E-stop open")
        if target_rad != self.target_rad[joint]:
            self._target_changed = True  # the next check in step() looks at the whole vector
        self.ramp_from_rad[joint] = self.demand_rad[joint]
        self.ramp_start_s[joint] = plant.time_s
        self.ramp_duration_s[joint] = max(interpolation_period_s, 1e-4)
        self.target_rad[joint] = target_rad

    def hold(self, joint: int) -> None:
        """Position mode at the present angle (enable, mode change, homing done)."""
        self.target_rad[joint] = self.ramp_from_rad[joint] = self.demand_rad[joint] = self.position_rad[joint]
        self.ramp_duration_s[joint] = 1e-4
        self.feed_forward_rad_s[joint] = 0.0
        self.mode[joint] = MODE_POSITION

    def check_safe_volume(self, plant) -> None:
        """Count entering the outside state of the commanded position (rate-limited)."""
        if not self._target_changed or plant.time_s - self._last_check_s < SAFE_VOLUME_CHECK_PERIOD_S - 1e-9:
            return
        self._target_changed = False
        self._last_check_s = plant.time_s
        self.safe_volume_checks += 1
        outside = self._outside_safe_volume(self.target_rad)
        if outside and not self.outside_safe_volume:
            problems = self.workspace.violations(self.target_rad)  # the readable text, only now
            plant.safety_counters.position_outside_safe_volume += 1
            plant.safety_counters.record(f"t={plant.time_s:.3f}s: commanded {problems[0] if problems else 'position'}")
        self.outside_safe_volume = outside

    def _outside_safe_volume(self, q_rad) -> bool:
        """Workspace.violations(q) != [] in one vectorised test (a tenth of its cost):
        a watched point outside the safe box, or strictly inside a keep-out box."""
        points = np.stack([p[0] for p in self.workspace.kin.points_batch(q_rad).values()])  # (points, 3)
        if np.any(points < self._safe_min_mm) or np.any(points > self._safe_max_mm):
            return True
        if not len(self._keep_out_min_mm):
            return False
        inside = (points[:, None, :] > self._keep_out_min_mm) & (points[:, None, :] < self._keep_out_max_mm)
        return bool(inside.all(axis=2).any())

    def step(self, dt_s: float, plant) -> None:
        self.check_safe_volume(plant)
        if not self.power:
            return
        mode = self.mode
        position = mode == MODE_POSITION
        fraction = np.clip((plant.time_s + dt_s - self.ramp_start_s) / self.ramp_duration_s, 0.0, 1.0)
        step = self.target_rad - self.ramp_from_rad
        self.demand_rad = self.ramp_from_rad + step * fraction
        raw = np.where(fraction < 1.0, step / self.ramp_duration_s, 0.0)
        self.feed_forward_rad_s += (raw - self.feed_forward_rad_s) * min(1.0, dt_s / self.feed_forward_filter_s)
        feed_forward = self.feed_forward_rad_s
        error = self.demand_rad - self.position_rad
        # Proportional approach, capped by the speed from which the joint can
        # still stop within the remaining error (no overshoot with limited torque).
        approach = np.sign(error) * np.minimum(
            np.abs(error) / self.time_constant_s, np.sqrt(2.0 * self.acceleration_rad_s2 * np.abs(error))
        )
        command = np.where(
            position,
            feed_forward + approach,
            np.where(mode == MODE_HOMING, self.homing_velocity_rad_s, 0.0),
        )
        np.clip(command, -self.max_velocity_rad_s, self.max_velocity_rad_s, out=command)
        limit = np.where(mode == MODE_QUICK_STOP, self.quick_stop_deceleration_rad_s2, self.acceleration_rad_s2) * dt_s
        change = np.clip(command - self.velocity_rad_s, -limit, limit)
        self.velocity_rad_s = np.where(mode == MODE_OFF, 0.0, self.velocity_rad_s + change)
        previous = self.position_rad
        self.position_rad = self.position_rad + self.velocity_rad_s * dt_s
        searching = mode == MODE_HOMING
        if searching.any():
            side_before, side_now = previous - HOME_SWITCH_RAD, self.position_rad - HOME_SWITCH_RAD
            for j in np.flatnonzero(searching & (side_before * side_now <= 0) & (side_before != 0)):
                self.position_rad[j] = HOME_SWITCH_RAD
                self.velocity_rad_s[j] = 0.0
                self.hold(j)
        # Plant-side faults (the drive sees fault_code and latches FAULT).
        following = position & (np.abs(self.demand_rad - self.position_rad) > self.following_window_rad)
        beyond = (self.position_rad < self.min_rad) | (self.position_rad > self.max_rad)
        if following.any() or beyond.any():
            self.following_error_faults += int(np.count_nonzero(following & (self.fault_code == 0) & ~beyond))
            self.fault_code = np.where(
                (self.fault_code == 0) & beyond, cia402.ERROR_POSITION_LIMIT,
                np.where((self.fault_code == 0) & following, cia402.ERROR_FOLLOWING, self.fault_code),
            )
            np.clip(self.position_rad, self.min_rad, self.max_rad, out=self.position_rad)
            stopped = following | beyond
            self.mode = np.where(stopped, MODE_OFF, self.mode)
            self.velocity_rad_s = np.where(stopped, 0.0, self.velocity_rad_s)

    # -------------------------------------------------------------- geometry
    def positions_rad(self) -> np.ndarray:
        """True joint angles (rad)."""
        return self.position_rad.copy()

    def flange_pose_world(self) -> np.ndarray:
        """4×4 pose of the flange in the world frame (mm)."""
        return forward_kinematics(self.position_rad)

    def pad_positions_world(self) -> np.ndarray:
        """(4, 3) world positions (mm) of the suction pads: the corners of an
        80 mm square around the pad centre, 180 mm along the flange z axis."""
        h = PAD_HALF_SIDE_MM
        local = np.array([[h, h, PAD_CENTRE_MM, 1.0], [-h, h, PAD_CENTRE_MM, 1.0],
                          [-h, -h, PAD_CENTRE_MM, 1.0], [h, -h, PAD_CENTRE_MM, 1.0]])
        return (self.flange_pose_world() @ local.T).T[:, :3]
