"""Homing against the simulated servo link: ordered groups, absolute encoders,
the refused second request, the abort, homed lost with drive power."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from cellctl.errors import MotionError, SafetyRangeError, SupervisorError
from cellctl.kinematics.config import ArmConfig
from cellctl.motion.homing import HomingSequencer
from cellctl.motion.jog import Jogger

from .conftest import close_motion_rig, make_motion_rig, quick_arm_config

SMALL_OFFSETS = np.radians([4.0, 3.0, -3.0, 5.0, -4.0, 3.0, 6.0])
SWITCH_HOMING = {name: {"absolute_encoder": False, "home_method": 19, "home_speed_rad_s": 0.6, "home_timeout_s": 3.0}
                 for name in ArmConfig().joint_names}


class CallOrder:
    """Wraps the real link's home() to record when each joint starts and ends (not a mock)."""

    def __init__(self, link) -> None:
        self.link = link
        self.events: list[tuple[str, str]] = []
        self.lock = threading.Lock()
        self._home = link._link.home
        link._link.home = self.home

    def home(self, joint, **kwargs):
        with self.lock:
            self.events.append(("start", joint))
        try:
            return self._home(joint, **kwargs)
        finally:
            with self.lock:
                self.events.append(("end", joint))


def test_groups_follow_the_sequence_numbers():
    groups = HomingSequencer(link=None, arm=ArmConfig()).groups()
    assert groups == [["S2", "E1"], ["S1", "S3"], ["E2", "W1", "W2"]]


@pytest.mark.rig(arm=quick_arm_config(**SWITCH_HOMING), initial_rad=SMALL_OFFSETS)
def test_switch_homing_runs_the_groups_in_order_and_validates_positions(motion_rig):
    rig = motion_rig
    order = CallOrder(rig.link)
    homing = HomingSequencer(rig.link, rig.arm)
    assert not any(homing.homed().values())
    status = homing.home(timeout_s=20.0)
    assert status.state == "done" and homing.all_homed()
    assert status.done == ["S2", "E1", "S1", "S3", "E2", "W1", "W2"]
    # A group starts only when the previous one has ended; members run together.
    position = {event: i for i, event in enumerate(order.events)}
    for earlier, later in ((["S2", "E1"], ["S1", "S3"]), (["S1", "S3"], ["E2", "W1", "W2"])):
        assert max(position[("end", j)] for j in earlier) < min(position[("start", j)] for j in later)
    assert position[("start", "E1")] < position[("end", "S2")]  # S2 and E1 together
    # The switches sit at true angle 0: the arm went there and now reads it.
    assert np.allclose(rig.true_positions(), 0.0, atol=0.02)
    assert np.allclose(rig.link.positions_rad(), rig.true_positions(), atol=5e-3)  # latched at 0.6 rad/s


@pytest.mark.rig(initial_rad=np.radians([160, 30, 0, 70, 0, 60, 0]))
def test_absolute_encoders_home_without_motion(motion_rig):
    rig = motion_rig
    before = rig.true_positions()
    reading = rig.link.positions_rad()
    HomingSequencer(rig.link, rig.arm).home(timeout_s=10.0)
    assert all(HomingSequencer(rig.link, rig.arm).homed().values())
    assert np.allclose(rig.true_positions(), before, atol=1e-6)  # nothing moved
    assert np.allclose(rig.link.positions_rad(), reading, atol=1e-4)  # the reading is kept


@pytest.mark.rig(arm=quick_arm_config(**SWITCH_HOMING), initial_rad=np.radians([30, 20, -20, 30, -30, 20, 30]))
def test_second_request_while_homing_is_refused_and_abort_cancels_the_sequence(motion_rig):
    rig = motion_rig
    homing = HomingSequencer(rig.link, rig.arm)
    homing.start()
    rig.wait_for(lambda: homing.active, what="homing running")
    with pytest.raises(SupervisorError, match="homing already in progress"):
        homing.start()
    homing.abort()
    with pytest.raises(MotionError, match="homing aborted"):
        homing.wait(timeout_s=10.0)
    assert homing.status.state == "aborted"
    homed = homing.homed()
    assert not homed["E2"] and not homed["W1"] and not homed["W2"]  # the last group never started
    assert homing.status.done == [] or homing.status.done == ["S2", "E1"]


@pytest.mark.rig(initial_rad=np.radians([160, 30, 0, 70, 0, 60, 0]))
def test_homed_state_is_lost_with_drive_power(motion_rig):
    rig = motion_rig
    homing = HomingSequencer(rig.link, rig.arm)
    homing.home(timeout_s=10.0)
    assert homing.all_homed()
    with rig.plant.lock:
        rig.plant.arm.set_power(False)
    rig.wait_for(lambda: not any(s.connected for s in rig.link.states().values()), what="drives silent")
    with rig.plant.lock:
        rig.plant.arm.set_power(True)
    rig.wait_for(lambda: all(s.connected for s in rig.link.states().values()), timeout_s=5.0, what="drives back")
    assert not any(homing.homed().values())


SOFT_W1 = quick_arm_config(W1={"min_deg": -160.0, "max_deg": 160.0})  # inside the drive's ±165°


@pytest.mark.rig(arm=SOFT_W1, initial_rad=np.radians([160, 30, 0, 70, 0, 159, 0]))
def test_soft_limits_apply_only_once_homed(motion_rig):
    rig = motion_rig
    jogger = Jogger(rig.link, rig.kin, rig.workspace)
    # Unhomed: the reading is not trusted, so the 160° soft limit does not apply
    # (the drive's own range, ±165°, still does): W1 may be jogged past it.
    jogger.step_joint("W1", np.radians(2.0))
    assert np.degrees(rig.true_positions()[5]) == pytest.approx(161.0, abs=0.1)
    jogger.step_joint("W1", np.radians(-2.0))
    HomingSequencer(rig.link, rig.arm).home(timeout_s=10.0)
    with pytest.raises(SafetyRangeError, match="joint W1 would end at 161.00 deg, beyond its soft limit"):
        jogger.step_joint("W1", np.radians(2.0))


OBSERVATION_DEG = [0.0, -26.462094564, 0.0, -66.157603236, -180.0, 87.380302199, 0.0]
# Switch homing; a following-error bound of a loaded 2-core CI machine (what is tested is where
# the arm ends, not how closely it follows).
SWITCH_HOMING_LOOSE = quick_arm_config(**{name: {**values, "following_error_max_rad": 0.2}
                                          for name, values in SWITCH_HOMING.items()})


@pytest.mark.rig(arm=SWITCH_HOMING_LOOSE, initial_rad=SMALL_OFFSETS)
def test_switch_homing_ends_in_the_home_posture_inside_the_safe_volume(motion_rig):
    rig = motion_rig
    homing = HomingSequencer(rig.link, rig.arm, home_posture_rad=np.radians(OBSERVATION_DEG),
                             workspace=rig.workspace, move_speed_fraction=0.3)
    status = homing.home(timeout_s=60.0)
    assert status.state == "done" and homing.all_homed()
    # Not straight up at the switches (the flange 1345 mm high, outside the safe volume):
    # in the home posture, the arm's truth inside it.
    assert np.allclose(np.degrees(rig.true_positions()), OBSERVATION_DEG, atol=0.5)
    assert rig.workspace.violations(rig.true_positions()) == []
    assert set(status.joints.values()) == {"at the home posture"}


@pytest.mark.rig(arm=SWITCH_HOMING_LOOSE, initial_rad=SMALL_OFFSETS)
def test_the_last_move_to_a_home_posture_outside_the_safe_volume_is_refused_before_it_moves(motion_rig):
    rig = motion_rig
    outside = np.radians([0, 90, 0, 60, 0, 30, 0])  # the wrist reaches past x = 600 mm
    homing = HomingSequencer(rig.link, rig.arm, home_posture_rad=outside, workspace=rig.workspace,
                             move_speed_fraction=0.3)
    with pytest.raises(MotionError, match=r"joints E2, W1, W2 referenced, but the move to the home posture "
                                          r"\(0\.0, 30\.0, 0\.0 deg\) failed: refused joint move: wrist .* leaves the safe volume"):
        homing.home(timeout_s=60.0)
    assert homing.status.joints["W1"] == "failed" and homing.status.joints["S2"] == "at the home posture"
    assert np.degrees(rig.true_positions()[5]) == pytest.approx(0.0, abs=0.5)  # W1 still at its switch
