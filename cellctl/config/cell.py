"""The cell configuration: one YAML file with a section per device and the
cycle's own settings.

Each section's model lives next to the code that uses it (drivers/…/config.py,
cellctl.kinematics.config); this module only assembles them, resolves the
files a section refers to (relative to the config file), and validates the
``sim:`` section through the simulated backends only when it is present —
production code never imports :mod:`sim_backends`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, field_validator, model_validator

from cellctl.config.cameras import CamerasConfig, load_cameras
from cellctl.config.loader import load_yaml, model_from_data
from cellctl.config.servo_joints import check_servo_joints, servo_joints_from_arm
from cellctl.errors import CONFIG_ERRORS, ConfigError
from cellctl.kinematics.config import DEFAULT_ARM_FILE, ArmConfig, load_arm_config
from drivers.camera.config import CamerasSection
from drivers.conveyor.config import ConveyorConfig
from drivers.io.config import IOConfig
from drivers.servo.config import ServoConfig

Millimetre = float


class BoxConfig(BaseModel):
    """A mailing box: where the pads release an item (world frame, mm)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    name: str
    x_mm: Millimetre
    y_mm: Millimetre
    z_mm: Millimetre  # the box opening's plane


class CycleConfig(BaseModel):
    """Settings of the pick-and-place cycle (cloth paper §4, move-on-sensing of 001)."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    ledger: Path = Path("/var/lib/cellctl/ledger.sqlite3")
    photo_dir: Path = Path("/var/lib/cellctl/photos")
    belt_speed_mm_s: Annotated[float, Field(gt=0, le=2000)] = 250.0
    # The model camera's optical axis (and the arrival photo-eye) and the point
    # under the hand's nominal observation pose, along the belt.
    model_station_y_mm: float = -900.0
    pick_station_y_mm: float = 0.0
    # The index brings the item's centre (the model photo's origin), not its leading
    # edge, under the observation pose: a long item stops with its centre half its
    # length short of the photo-eye, and half of it would lie outside the hand
    # cameras' view.  The belt's travel as a unit vector in the model camera's image
    # (u to the right, v down); (0, -1) = items move up the image, as in the simulated cell.
    centre_items_at_pick: bool = True
    belt_direction_in_model_image: tuple[float, float] = (0.0, -1.0)
    belt_x_mm: float = -700.0
    belt_surface_z_mm: float = -180.0
    observation_distance_mm: Annotated[float, Field(gt=100, lt=2000)] = 685.0
    # Recognise → move → recognise again until the correction is below this (001: 2 mm).
    servo_tolerance_mm: Annotated[float, Field(gt=0)] = 2.0
    servo_tolerance_deg: Annotated[float, Field(gt=0)] = 2.0
    servo_max_iterations: Annotated[int, Field(ge=1, le=20)] = 4
    approach_height_mm: Annotated[float, Field(gt=0)] = 80.0
    vacuum_timeout_s: Annotated[float, Field(gt=0)] = 1.0
    pick_retries: Annotated[int, Field(ge=0, le=5)] = 1
    release_timeout_s: Annotated[float, Field(gt=0)] = 1.0
    blow_off_s: Annotated[float, Field(gt=0)] = 0.15
    drop_height_mm: Annotated[float, Field(ge=0)] = 100.0
    # Fraction of the arm's speed limits for the cycle's moves (accelerations by
    # its square).  Start a new cell slow and raise it once the moves are proven.
    arm_speed_fraction: Annotated[float, Field(gt=0, le=1)] = 1.0
    # Largest tilt of the suction pads from level while carrying an item (deg):
    # a cloth held by cups peels off when they tip; moves are planned within it.
    max_carry_tilt_deg: Annotated[float, Field(gt=0, le=45)] = 8.0
    # The taught observation posture (S1..W2, deg) that fixes which of the redundant
    # arm's configurations the cycle works in; null: a built-in elbow-up posture.
    observation_joints_deg: tuple[float, float, float, float, float, float, float] | None = None
    # Where homing leaves the arm (S1..W2, deg): each joint goes there as soon as it is
    # referenced.  Taught, inside the safe volume (checked at start-up); null: the
    # observation posture above.
    home_joints_deg: tuple[float, float, float, float, float, float, float] | None = None
    # Fraction of the joints' speed limits for those moves (accelerations by its square).
    home_speed_fraction: Annotated[float, Field(gt=0, le=1)] = 0.2
    # Where the recognition runs: "worker", a process of its own started at connect
    # (the GA never holds the daemon's GIL against the interlock loop and the API),
    # or "in_process", the cycle's thread (unit tests, debugging).
    recognition: Literal["worker", "in_process"] = "worker"
    # A recognition not answered within this (real s) fails; the worker is replaced.
    recognition_timeout_s: Annotated[float, Field(gt=0, le=600)] = 60.0
    boxes: list[BoxConfig] = Field(default_factory=list)
    # The reject lane is the belt's end: a rejected item is not picked, the
    # belt carries it past the belt-end photo-eye into the reject bin.
    # item id -> box name; items without an entry take the next free box in order.
    orders: dict[str, str] = Field(default_factory=dict)
    # One of boxes kept as the put-back station, never given to an item: at a controlled
    # stop, a held item that cannot go into its box, and whose spot on the belt has moved
    # on, goes there (rejected).  null: none (such an item is flagged and the cell aborts).
    put_back_station: str | None = None

    @model_validator(mode="after")
    def _put_back_station_is_a_box(self) -> "CycleConfig":
        station = self.put_back_station
        if station is not None:
            names = [box.name for box in self.boxes]
            if station not in names:
                raise ValueError(f"put_back_station: {station!r} is not one of boxes ({', '.join(names) or 'none'})")
            if station in self.orders.values():
                raise ValueError(f"put_back_station: {station!r} is an order's box; keep it for put-backs")
        return self

    @field_validator("belt_direction_in_model_image")
    @classmethod
    def _unit_direction(cls, value: tuple[float, float]) -> tuple[float, float]:
        norm = math.hypot(*value)
        if not (math.isfinite(norm) and abs(norm - 1.0) < 0.01):
            raise ValueError(f"must be a unit vector (u, v), e.g. [0, -1]; got {list(value)} (length {norm:.3g})")
        return (value[0] / norm, value[1] / norm)


class CellConfig(BaseModel):
    """``cell.yaml``: every device section plus the cycle."""

    model_config = ConfigDict(extra="forbid", arbitrary_types_allowed=True)
    conveyor: ConveyorConfig = Field(default_factory=ConveyorConfig)
    io: IOConfig = Field(default_factory=IOConfig)
    servo: ServoConfig = Field(default_factory=ServoConfig)
    cameras: CamerasSection = Field(default_factory=CamerasSection)
    arm: ArmConfig | None = None
    arm_file: Path | None = None
    cycle: CycleConfig = Field(default_factory=CycleConfig)
    # The plant link (docs/plant.md): validated by cellctl.plant.settings.plant_sections
    # when the daemon starts it (kept opaque here, as sim).
    mqtt: dict[str, Any] | None = None
    opcua: dict[str, Any] | None = None
    # The simulated cell's section: validated by sim_backends.config.SimSection
    # when the simulation starts (kept opaque here, see the module docstring).
    sim: dict[str, Any] | None = None

    # Set by load_cell_config: the directory relative paths are taken from.
    _base_dir: Path = PrivateAttr(default=Path("."))

    @property
    def base_dir(self) -> Path:
        return self._base_dir

    @model_validator(mode="after")
    def _one_arm(self) -> "CellConfig":
        if self.arm is not None and self.arm_file is not None:
            raise ValueError("give either arm or arm_file, not both")
        return self

    def resolve(self, path: Path) -> Path:
        return path if path.is_absolute() else (self.base_dir / path)

    def arm_config(self) -> ArmConfig:
        if self.arm is not None:
            return self.arm
        return load_arm_config(self.resolve(self.arm_file) if self.arm_file else None)

    @property
    def arm_source(self) -> str:
        """Where :meth:`arm_config` comes from, for error messages."""
        if self.arm is not None:
            return "the arm section"
        return str(self.resolve(self.arm_file) if self.arm_file else DEFAULT_ARM_FILE)

    def camera_calibration(self) -> CamerasConfig:
        return load_cameras(self.resolve(self.cameras.calibration))


def load_cell_config(path: str | Path, *, check_files: bool = True) -> CellConfig:
    """Load a cell file; relative paths inside it are relative to the file.

    The arm is always loaded: the servo link's joint ranges and speeds are
    derived from it when the servo section gives no ``joints``, and checked
    against it when it does (:mod:`cellctl.config.servo_joints`).  With
    ``check_files`` the other files it names (cameras.yaml) are loaded too, so
    that one call reports the first wrong key anywhere.
    """
    path = Path(path)
    data = load_yaml(path)
    config = model_from_data(data, CellConfig, source=str(path))
    config._base_dir = path.resolve().parent
    arm = config.arm_config()
    if "joints" in config.servo.model_fields_set:
        check_servo_joints(config.servo, arm, source=str(path), arm_source=config.arm_source)
    # Equal where the file gave them (checked above); the rest (acceleration and jerk) from the arm.
    config.servo = servo_joints_from_arm(config.servo, arm, source=str(path), arm_source=config.arm_source)
    if check_files:
        config.camera_calibration()
        _check_one_hand_frame(arm, config.cameras, source=str(path))
        if config.sim is not None:
            _check_sim_section(config.sim, source=str(path))
    return config


def _check_one_hand_frame(arm: ArmConfig, cameras: CamerasSection, *, source: str) -> None:
    """The camera rig's Σ_H is written twice (arm tools and camera section): they must agree."""
    import numpy as np

    if not np.allclose(arm.tools.hand.matrix, cameras.T_flange_hand_array, atol=1e-6):
        raise ConfigError(
            f"{source}: cameras.T_flange_hand disagrees with the arm's tools.hand "
            f"(xyz_mm={arm.tools.hand.xyz_mm}, rpy_deg={arm.tools.hand.rpy_deg}); make them equal"
        )


def _check_sim_section(section: dict[str, Any], *, source: str) -> None:
    from drivers.registry import load_object

    try:
        model = load_object("sim_backends.config:SimSection")
    except (*CONFIG_ERRORS, ModuleNotFoundError):
        return  # a production install without the simulated devices: nothing to check
    try:
        model_from_data(section, model, source=source)
    except ConfigError as err:
        # Prefix the key path with the section name.
        text = str(err)
        prefix = f"{source}: "
        raise ConfigError(prefix + "sim." + text[len(prefix):] if text.startswith(prefix) else text) from err
