"""The servo link's joint ranges and speeds, from the arm: one value, one place.

The arm file (``config/arm.yaml``, :class:`~cellctl.kinematics.config.ArmConfig`)
holds each joint's range (``min_deg``, ``max_deg``), rated speed
(``speed_max_rad_s``), acceleration and jerk; the trajectories are planned
within them, and the servo streamer's stop stays within them.  The servo
link checks every commanded sample against its own copy (``min_rad``,
``max_rad``, ``max_velocity_rad_s`` of :class:`drivers.servo.config.DriveJointConfig`:
drivers stand alone and cannot read the arm).  When the cell config is loaded
that copy is derived from the arm where the servo section gives no ``joints``,
and checked against it where it does: a range or speed that disagrees is a
:class:`~cellctl.errors.ConfigError` naming the joint and both values.

>>> from cellctl.kinematics.config import ArmConfig
>>> from drivers.servo.config import ServoConfig
>>> arm = ArmConfig()
>>> ranges = [j.model_dump(exclude={"max_acceleration_rad_s2", "max_jerk_rad_s3"}) for j in ServoConfig().joints]
>>> servo = ServoConfig.model_validate({"joints": [{**j, "max_rad": 1.7} if j["name"] == "S2" else j for j in ranges]})
>>> check_servo_joints(servo, arm, source="cell.yaml", arm_source="arm.yaml")
Traceback (most recent call last):
...
cellctl.errors.ConfigError: cell.yaml: servo.joints S2: max_rad 1.7 disagrees with arm.yaml joint S2: max_deg 94 = 1.640609497 rad; make them equal, or leave servo.joints out to take them from the arm
>>> derived = servo_joints_from_arm(ServoConfig(), arm.model_copy(update={"joints": [
...     j.model_copy(update={"max_deg": 90.0}) if j.name == "E1" else j for j in arm.joints]}))
>>> round(derived.joints[3].max_rad, 6), derived.joints[3].node
(1.570796, 4)
"""

from __future__ import annotations

import math

from cellctl.errors import ConfigError
from cellctl.kinematics.config import ArmConfig
from drivers.servo.config import ServoConfig

#: Radians: the servo file writes its limits to 9 decimals.
TOLERANCE_RAD = 1e-6


def _pairs(servo: ServoConfig, arm: ArmConfig, *, source: str, arm_source: str):
    servo_names, arm_names = [j.name for j in servo.joints], arm.joint_names
    if servo_names != arm_names:
        raise ConfigError(f"{source}: servo.joints are {', '.join(servo_names)} but {arm_source} has "
                          f"{', '.join(arm_names)}; the servo link drives the arm's joints, in its order")
    return zip(servo.joints, arm.joints)


def check_servo_joints(servo: ServoConfig, arm: ArmConfig, *, source: str, arm_source: str) -> None:
    """Refuse servo joint ranges or speeds that disagree with the arm's."""
    for drive, joint in _pairs(servo, arm, source=source, arm_source=arm_source):
        for servo_key, value, arm_key, arm_value, arm_rad in (
            ("min_rad", drive.min_rad, "min_deg", joint.min_deg, math.radians(joint.min_deg)),
            ("max_rad", drive.max_rad, "max_deg", joint.max_deg, math.radians(joint.max_deg)),
            ("max_velocity_rad_s", drive.max_velocity_rad_s, "speed_max_rad_s", joint.speed_max_rad_s,
             joint.speed_max_rad_s),
            ("max_acceleration_rad_s2", drive.max_acceleration_rad_s2, "acceleration_max_rad_s2",
             joint.acceleration_max_rad_s2, joint.acceleration_max_rad_s2),
            ("max_jerk_rad_s3", drive.max_jerk_rad_s3, "jerk_max_rad_s3", joint.jerk_max_rad_s3, joint.jerk_max_rad_s3),
        ):
            if servo_key in ("max_acceleration_rad_s2", "max_jerk_rad_s3") and servo_key not in drive.model_fields_set:
                continue  # left out of the servo section: taken from the arm at load (servo_joints_from_arm)
            if abs(value - arm_rad) > TOLERANCE_RAD:
                unit = {"speed_max_rad_s": "rad/s", "acceleration_max_rad_s2": "rad/s²",
                        "jerk_max_rad_s3": "rad/s³"}.get(arm_key, "rad")
                raise ConfigError(
                    f"{source}: servo.joints {drive.name}: {servo_key} {value:.9g} disagrees with {arm_source} "
                    f"joint {joint.name}: {arm_key} {arm_value:g} = {arm_rad:.9f} {unit}; make them equal, "
                    "or leave servo.joints out to take them from the arm"
                )


def servo_joints_from_arm(servo: ServoConfig, arm: ArmConfig, *, source: str = "servo",
                          arm_source: str = "arm") -> ServoConfig:
    """``servo`` with each joint's range and speed taken from ``arm`` (node-ids,
    encoder counts and gear ratios stay the servo section's)."""
    joints = [
        {**drive.model_dump(), "min_rad": math.radians(joint.min_deg), "max_rad": math.radians(joint.max_deg),
         "max_velocity_rad_s": joint.speed_max_rad_s, "max_acceleration_rad_s2": joint.acceleration_max_rad_s2,
         "max_jerk_rad_s3": joint.jerk_max_rad_s3}
        for drive, joint in _pairs(servo, arm, source=source, arm_source=arm_source)
    ]
    return ServoConfig.model_validate({**servo.model_dump(), "joints": joints})
