"""The arm's configuration: the ``arm:`` section of the cell configuration.

Lengths in millimetres and angles in degrees at this edge (YAML); the
properties below hand out mm and radians to the code.  The joints (DH table,
ranges, speeds, homing) have one home, ``config/arm.yaml`` (the PA-10-7C of
Choreonoid's public model, MAGIKS agrees; standard, distal Denavit–Hartenberg):
:class:`ArmConfig` without ``joints`` reads them from there, and the servo
link's ranges and speeds are derived from or checked against the cell's arm
(:mod:`cellctl.config.servo_joints`).

Speed, acceleration and jerk limits of the PA-10 are not published: the
file's values are conservative, TO CONFIRM with the arm's manual
(docs/kinematics.md).

>>> arm = ArmConfig()
>>> [j.name for j in arm.joints]
['S1', 'S2', 'S3', 'E1', 'E2', 'W1', 'W2']
>>> round(float(arm.max_speed_rad_s[6]), 4)
6.2832
>>> from cellctl.config.loader import model_from_data
>>> model_from_data({"joints": arm.model_dump()["joints"][:3]}, ArmConfig, source="arm.yaml")
Traceback (most recent call last):
...
cellctl.errors.ConfigError: arm.yaml: joints: the PA-10-7C has 7 joints, got 3
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Annotated

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from cellctl.config.loader import load_model, model_from_data
from cellctl.errors import ConfigError

JOINT_NAMES = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")

Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class JointConfig(_Strict):
    """One revolute joint: its DH row (standard DH: Rz(θ+offset)·Tz(d)·Tx(a)·Rx(α)),
    its limits and its homing."""

    name: str
    d_mm: float
    a_mm: float = 0.0
    alpha_deg: float
    offset_deg: float = 0.0
    min_deg: float
    max_deg: float
    speed_max_rad_s: Positive
    acceleration_max_rad_s2: Positive
    jerk_max_rad_s3: Positive
    # Servo-side supervision: |commanded - actual| above this aborts the motion.
    following_error_max_rad: Positive = 0.035  # below the drives' own window (0x6065, 0.05 rad)
    # Joints with the same sequence number home together, lowest number first.
    home_sequence: Annotated[int, Field(ge=0)] = 0
    home_position_deg: float = 0.0
    # CiA 402 homing method (0x6098): 19 = search the home switch; 37 = the current position.
    home_method: int = 19
    home_speed_rad_s: Positive = 0.1
    home_timeout_s: Positive = 60.0
    # An absolute encoder needs no search: homing only reads (validates) the position.
    absolute_encoder: bool = False

    @model_validator(mode="after")
    def _limits_ordered(self) -> "JointConfig":
        if not self.min_deg < self.max_deg:
            raise ValueError(f"joint {self.name}: min_deg {self.min_deg} must be below max_deg {self.max_deg}")
        if not self.min_deg <= self.home_position_deg <= self.max_deg:
            raise ValueError(f"joint {self.name}: home_position_deg {self.home_position_deg} is outside its limits")
        return self


DEFAULT_ARM_FILE = Path(__file__).resolve().parents[2] / "config" / "arm.yaml"


@functools.cache
def _built_in_joints() -> tuple[JointConfig, ...]:
    """The joints of ``config/arm.yaml``: the one place for the PA-10's DH table,
    joint ranges and speeds (the servo link's limits are derived from it too)."""
    from cellctl.config.loader import load_yaml

    source = str(DEFAULT_ARM_FILE)
    if not DEFAULT_ARM_FILE.is_file():
        raise ConfigError(f"{source}: the built-in arm file is not there (an install without the source tree?); "
                          "give the cell config an arm_file")
    data = load_yaml(DEFAULT_ARM_FILE)
    if not isinstance(data, dict) or not isinstance(data.get("joints"), list):
        raise ConfigError(f"{source}: joints: missing; the built-in joints are read from this file")
    return tuple(model_from_data({"joints": data["joints"]}, ArmConfig, source=source).joints)


class ToolTransform(_Strict):
    """Pose of a tool frame in the flange frame: Trans(xyz_mm) · Rz(yaw)·Ry(pitch)·Rx(roll)."""

    xyz_mm: Vec3 = [0.0, 0.0, 0.0]
    rpy_deg: Vec3 = [0.0, 0.0, 0.0]

    @property
    def matrix(self) -> np.ndarray:
        from cellctl.kinematics.rotations import transform_from_xyz_rpy

        return transform_from_xyz_rpy(self.xyz_mm, np.radians(self.rpy_deg))


class ToolsConfig(_Strict):
    # Σ_H (the camera rig): 100 mm beyond the flange along flange z, axes = flange axes.
    hand: ToolTransform = ToolTransform(xyz_mm=[0.0, 0.0, 100.0])
    # Centre of the four suction pads: 180 mm along flange z.
    pad_centre: ToolTransform = ToolTransform(xyz_mm=[0.0, 0.0, 180.0])


class Box(_Strict):
    """An axis-aligned box in the world frame (mm)."""

    name: str
    min_mm: Vec3
    max_mm: Vec3

    @model_validator(mode="after")
    def _ordered(self) -> "Box":
        if not all(lo < hi for lo, hi in zip(self.min_mm, self.max_mm)):
            raise ValueError(f"box {self.name}: min_mm {self.min_mm} must be below max_mm {self.max_mm} on every axis")
        return self


def _default_keep_out() -> list[Box]:
    return [
        Box(name="conveyor frame", min_mm=[-960, -1700, -900], max_mm=[-440, 700, -185]),
        Box(name="camera mast", min_mm=[-1000, -960, -180], max_mm=[-940, -840, 900]),
        # The box rack as one solid block up to its top at z = -260 (openings
        # included): the tools stay above the rack and drop items from above.
        Box(name="box rack", min_mm=[-335, 260, -900], max_mm=[345, 940, -260]),
    ]


class WorkspaceConfig(_Strict):
    """The safe-range rule (002_…): every checked point stays inside
    ``safe_volume`` and outside every ``keep_out`` box, along the whole path."""

    safe_volume: Box = Box(name="safe volume", min_mm=[-1200, -700, -420], max_mm=[600, 1300, 1300])
    keep_out: list[Box] = Field(default_factory=_default_keep_out)


class CartesianLimits(_Strict):
    speed_max_mm_s: Positive = 500.0
    acceleration_max_mm_s2: Positive = 2000.0
    jerk_max_mm_s3: Positive = 10000.0
    angular_speed_max_rad_s: Positive = 1.5
    angular_acceleration_max_rad_s2: Positive = 6.0
    angular_jerk_max_rad_s3: Positive = 30.0


class JogConfig(_Strict):
    # ISO 10218-1 reduced speed: at most 250 mm/s at the tool in manual mode.
    manual_tool_speed_max_mm_s: Positive = 250.0
    # A continuous jog stops (controlled deceleration) without a keep-alive within this time.
    keepalive_timeout_s: Positive = 0.2
    joint_speed_fraction: Annotated[float, Field(gt=0, le=1)] = 0.25


class ArmConfig(_Strict):
    joints: list[JointConfig] = Field(default_factory=lambda: list(_built_in_joints()))
    tools: ToolsConfig = ToolsConfig()
    workspace: WorkspaceConfig = WorkspaceConfig()
    cartesian: CartesianLimits = CartesianLimits()
    jog: JogConfig = JogConfig()
    servo_period_s: Annotated[float, Field(gt=0, le=0.1)] = 0.004
    # A trajectory starts only if the measured position is this close to its first sample.
    start_tolerance_rad: Positive = 0.01

    @field_validator("joints")
    @classmethod
    def _seven(cls, value: list[JointConfig]) -> list[JointConfig]:
        if len(value) != 7:
            raise ValueError(f"the PA-10-7C has 7 joints, got {len(value)}")
        names = [j.name for j in value]
        if len(set(names)) != 7:
            raise ValueError(f"joint names must be unique, got {names}")
        return value

    # --- arrays in code units (mm, rad) -----------------------------------
    def _array(self, attribute: str) -> np.ndarray:
        return np.array([getattr(j, attribute) for j in self.joints], dtype=float)

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def d_mm(self) -> np.ndarray:
        return self._array("d_mm")

    @property
    def a_mm(self) -> np.ndarray:
        return self._array("a_mm")

    @property
    def alpha_rad(self) -> np.ndarray:
        return np.radians(self._array("alpha_deg"))

    @property
    def offset_rad(self) -> np.ndarray:
        return np.radians(self._array("offset_deg"))

    @property
    def lower_rad(self) -> np.ndarray:
        return np.radians(self._array("min_deg"))

    @property
    def upper_rad(self) -> np.ndarray:
        return np.radians(self._array("max_deg"))

    @property
    def max_speed_rad_s(self) -> np.ndarray:
        return self._array("speed_max_rad_s")

    @property
    def max_acceleration_rad_s2(self) -> np.ndarray:
        return self._array("acceleration_max_rad_s2")

    @property
    def max_jerk_rad_s3(self) -> np.ndarray:
        return self._array("jerk_max_rad_s3")

    @property
    def following_error_max_rad(self) -> np.ndarray:
        return self._array("following_error_max_rad")

    def joint_index(self, name: str) -> int:
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise ValueError(f"unknown joint {name!r}; joints are {', '.join(self.joint_names)}") from None


def load_arm_config(path: str | Path | None = None) -> ArmConfig:
    """Load an arm file (``config/arm.yaml`` layout); ``None`` = the built-in defaults."""
    if path is None:
        return ArmConfig()
    return load_model(path, ArmConfig)
