"""The plant counts commanded positions outside the safe volume on its own."""

from __future__ import annotations

import numpy as np
import pytest

from cellctl.kinematics.config import ArmConfig, Box, WorkspaceConfig
from cellctl.kinematics.ik import Pa10Kinematics
from cellctl.kinematics.rotations import transform_from_xyz_rpy
from sim_backends.config import OBSERVATION_JOINTS_DEG
from sim_backends.plant import Plant
from sim_backends.plant.arm import MODE_POSITION, SAFE_VOLUME_CHECK_PERIOD_S, Arm

OBSERVATION_RAD = np.radians(OBSERVATION_JOINTS_DEG)


def _plant(**arm_kwargs) -> tuple[Plant, Arm]:
    plant = Plant()
    arm = plant.add("arm", Arm(initial_rad=OBSERVATION_RAD, **arm_kwargs))
    arm.mode[:] = MODE_POSITION
    arm.following_window_rad[:] = 100.0  # these tests look at targets, not at the tracking
    return plant, arm


def _command(plant: Plant, arm: Arm, q_rad) -> None:
    for joint, angle in enumerate(q_rad):
        arm.set_target(joint, float(angle), 0.004, plant)


def _run(plant: Plant, seconds: float) -> None:
    plant.advance_to(plant.time_s + seconds)


def _pad_centre_at(xyz_mm) -> np.ndarray:
    """Joints that put the pad centre at ``xyz_mm``, pads facing down, near the observation pose."""
    result = Pa10Kinematics().ik(transform_from_xyz_rpy(xyz_mm, np.radians([180.0, 0.0, 0.0])),
                                 near=OBSERVATION_RAD, tool="pad_centre")
    assert result.ok, result.reason
    return result.joints_rad


def test_normal_moves_around_the_observation_pose_count_nothing():
    plant, arm = _plant()
    for k in range(20):  # small CSP steps, as a trajectory streams them
        _command(plant, arm, OBSERVATION_RAD + np.radians(0.2 * k))
        _run(plant, 0.004)
    _run(plant, 0.1)
    assert arm.safe_volume_checks > 0  # it did look
    assert plant.safety_counters.position_outside_safe_volume == 0
    assert not arm.outside_safe_volume and plant.safety_counters.events == []


def test_a_target_into_the_conveyor_frame_counts_one_event_while_it_stays_there():
    plant, arm = _plant()
    into_belt = _pad_centre_at([-700.0, 0.0, -250.0])  # 70 mm below the belt surface
    _command(plant, arm, into_belt)
    _run(plant, 0.05)
    assert plant.safety_counters.position_outside_safe_volume == 1
    [event] = plant.safety_counters.events
    assert event.startswith("t=") and "pad centre" in event and "conveyor frame" in event
    for k in range(10):  # still outside, still moving: the same event
        _command(plant, arm, into_belt + np.radians(0.05 * (k + 1)))
        _run(plant, 0.03)
    assert plant.safety_counters.position_outside_safe_volume == 1
    _command(plant, arm, OBSERVATION_RAD)  # back inside, then out again: a second event
    _run(plant, 0.05)
    assert not arm.outside_safe_volume
    _command(plant, arm, into_belt)
    _run(plant, 0.05)
    assert plant.safety_counters.position_outside_safe_volume == 2
    assert plant.safety_counters.motion_while_estop_open == 0  # counted apart


def test_a_target_below_the_safe_volume_counts_even_before_homing():
    plant, arm = _plant(power_up_encoder_zero_rad=np.full(7, 0.3))  # encoders read 0.3 rad off
    assert not arm.homed.any()
    _command(plant, arm, _pad_centre_at([-300.0, -500.0, -450.0]))  # below the floor of the box at -420
    _run(plant, 0.05)
    assert plant.safety_counters.position_outside_safe_volume == 1
    assert "leaves the safe volume" in plant.safety_counters.events[0]


def test_the_check_is_rate_limited_and_runs_only_after_a_target_changed():
    plant, arm = _plant()
    duration_s = 0.4
    steps = round(duration_s / Plant.STEP_PLANT_S)
    for k in range(steps):  # a new target at every plant step
        arm.set_target(0, float(OBSERVATION_RAD[0] + 1e-4 * (k + 1)), 0.004, plant)
        _run(plant, Plant.STEP_PLANT_S)
    limit = duration_s / SAFE_VOLUME_CHECK_PERIOD_S + 1
    assert limit - 3 <= arm.safe_volume_checks <= limit
    _run(plant, SAFE_VOLUME_CHECK_PERIOD_S)  # the last change still gets its check ...
    checks = arm.safe_volume_checks
    assert checks <= limit + 1
    _run(plant, 0.5)  # ... and then nothing changes: nothing to check
    assert arm.safe_volume_checks == checks


def test_the_safe_volume_is_the_one_of_the_given_arm_config():
    small = ArmConfig(workspace=WorkspaceConfig(
        safe_volume=Box(name="safe volume", min_mm=[-1200, -700, 600], max_mm=[600, 1300, 1300]), keep_out=[]))
    plant, arm = _plant(arm_config=small)
    _command(plant, arm, OBSERVATION_RAD + np.radians(0.5))  # the pads at z ≈ 535 are below 600 here
    _run(plant, 0.05)
    assert plant.safety_counters.position_outside_safe_volume == 1
    assert "z in [600, 1300]" in plant.safety_counters.events[0]


def test_sim_serve_hands_the_cells_arm_section_to_the_plant(tmp_path):
    from sim_backends.serve import _arm_config

    section = {"workspace": {"safe_volume": {"name": "safe volume", "min_mm": [-1000, -600, -400],
                                             "max_mm": [500, 1200, 1200]}}}
    arm_config = _arm_config({"arm": section}, tmp_path / "cell.yaml")
    assert Arm(arm_config=arm_config).workspace.config.safe_volume.min_mm == [-1000, -600, -400]
    (tmp_path / "arm.yaml").write_text("workspace:\n  keep_out: []\n")
    assert _arm_config({"arm_file": "arm.yaml"}, tmp_path / "cell.yaml").workspace.keep_out == []
    from cellctl.errors import ConfigError

    with pytest.raises(ConfigError, match="either arm or arm_file"):
        _arm_config({"arm": section, "arm_file": "arm.yaml"}, tmp_path / "cell.yaml")


def test_the_plant_of_sim_serve_counts_against_the_configs_workspace(tmp_path):
    from sim_backends.serve import start_cell

    (tmp_path / "arm.yaml").write_text(
        "workspace:\n  safe_volume: {name: safe volume, min_mm: [-1100, -600, -400], max_mm: [500, 1200, 1200]}\n"
        "  keep_out: []\n")
    (tmp_path / "cell.yaml").write_text("arm_file: arm.yaml\nsim: {items: []}\n")
    with start_cell(tmp_path / "cell.yaml", services=()) as cell:
        workspace = cell.plant.arm.workspace.config
    assert workspace.safe_volume.min_mm == [-1100, -600, -400] and workspace.keep_out == []


def test_the_quick_test_agrees_with_the_workspace_check_on_random_configurations():
    _, arm = _plant()
    kinematics = arm.workspace.kin
    rng = np.random.default_rng(7)
    outcomes = []
    for _ in range(400):
        q = rng.uniform(kinematics.lower, kinematics.upper)
        quick, full = arm._outside_safe_volume(q), bool(arm.workspace.violations(q))
        assert quick == full, np.degrees(q).round(1)
        outcomes.append(full)
    assert 0 < sum(outcomes) < len(outcomes)  # both kinds were met
