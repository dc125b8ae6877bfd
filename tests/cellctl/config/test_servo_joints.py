"""One value, one place: the joints' ranges and speeds live in config/arm.yaml;
the servo link's copy is derived from it or refused when it disagrees."""

from __future__ import annotations

import math

import pytest
import yaml

from cellctl.config.cell import load_cell_config
from cellctl.config.loader import load_yaml
from cellctl.config.servo_joints import check_servo_joints
from cellctl.errors import ConfigError
from cellctl.kinematics.config import DEFAULT_ARM_FILE, load_arm_config
from drivers.servo.config import ServoConfig
from tests.conftest import REPO

CONFIG = REPO / "config"


def _cell(tmp_path, *, servo_joints=None, arm=None) -> dict:
    """The simulated cell's file in tmp_path (its cameras and arm files next to it)."""
    data = load_yaml(CONFIG / "cell.sim.yaml")
    (tmp_path / "cameras.yaml").write_text((CONFIG / "cameras.yaml").read_text())
    arm_data = load_yaml(DEFAULT_ARM_FILE)
    if arm is not None:
        arm(arm_data)
    (tmp_path / "arm.yaml").write_text(yaml.safe_dump(arm_data))
    if servo_joints is not None:
        data["servo"]["joints"] = servo_joints
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _shipped_servo_joints() -> list[dict]:
    # Ranges and speeds only: acceleration and jerk left to the arm file.
    return [joint.model_dump(exclude={"max_acceleration_rad_s2", "max_jerk_rad_s3"}) for joint in ServoConfig().joints]


def test_servo_limits_that_disagree_with_the_arm_file_fail_to_load_naming_the_joint(tmp_path):
    joints = _shipped_servo_joints()
    joints[1]["max_rad"] = 1.7  # S2: the arm file says 94 deg = 1.640609497 rad
    with pytest.raises(ConfigError) as caught:
        load_cell_config(_cell(tmp_path, servo_joints=joints))
    message = str(caught.value)
    assert "\n" not in message
    assert message.startswith(f"{tmp_path / 'cell.yaml'}: servo.joints S2: max_rad 1.7 disagrees with ")
    assert f"{tmp_path / 'arm.yaml'} joint S2: max_deg 94 = 1.640609497 rad" in message


def test_a_servo_speed_that_disagrees_is_refused_naming_the_joint(tmp_path):
    joints = _shipped_servo_joints()
    joints[5]["max_velocity_rad_s"] = 3.0  # W1: the arm file says 2π rad/s
    with pytest.raises(ConfigError, match=r"servo.joints W1: max_velocity_rad_s 3 disagrees with .*arm.yaml "
                                          r"joint W1: speed_max_rad_s 6.28319 = 6.283185307 rad/s"):
        load_cell_config(_cell(tmp_path, servo_joints=joints))


def test_a_changed_arm_file_is_checked_against_servo_joints_given_in_full(tmp_path):
    def narrower_elbow(arm):
        arm["joints"][3]["min_deg"], arm["joints"][3]["max_deg"] = -120.0, 120.0

    with pytest.raises(ConfigError, match=r"servo.joints E1: min_rad -2.39110108 disagrees with .* min_deg -120"):
        load_cell_config(_cell(tmp_path, servo_joints=_shipped_servo_joints(), arm=narrower_elbow))


def test_servo_joints_in_another_order_are_refused(tmp_path):
    joints = _shipped_servo_joints()
    joints[0], joints[1] = joints[1], joints[0]
    with pytest.raises(ConfigError, match="servo.joints are S2, S1, S3, .* the servo link drives the arm's joints"):
        load_cell_config(_cell(tmp_path, servo_joints=joints))


def test_without_servo_joints_the_ranges_and_speeds_come_from_the_arm_file(tmp_path):
    def changed(arm):
        arm["joints"][3]["min_deg"], arm["joints"][3]["max_deg"] = -120.0, 120.0
        arm["joints"][6]["speed_max_rad_s"] = 5.0

    config = load_cell_config(_cell(tmp_path, arm=changed))
    e1, w2 = config.servo.joints[3], config.servo.joints[6]
    assert (e1.name, e1.min_rad, e1.max_rad) == ("E1", math.radians(-120.0), math.radians(120.0))
    assert (w2.name, w2.max_velocity_rad_s) == ("W2", 5.0)
    # What the servo section does not repeat stays its own: node-ids and gear ratios.
    assert [j.node for j in config.servo.joints] == [1, 2, 3, 4, 5, 6, 7]
    assert e1.gear_ratio == ServoConfig().joints[3].gear_ratio
    assert config.servo.interface == "slcan"  # the rest of the section is as written


def test_the_drivers_built_in_servo_joints_agree_with_the_arm_file():
    # drivers/ stand alone (no cellctl import), so their defaults are a copy: checked here.
    check_servo_joints(ServoConfig(), load_arm_config(DEFAULT_ARM_FILE), source="drivers/servo/config.py",
                       arm_source=str(DEFAULT_ARM_FILE))


def test_the_shipped_servo_section_leaves_ranges_and_speeds_to_the_arm_file():
    section = load_yaml(CONFIG / "servo.sim.yaml")["servo"]
    assert "joints" not in section
