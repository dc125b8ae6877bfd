"""The ``sim:`` section of the simulated cell's configuration.

::

    sim:
      speed: 1.0                  # plant clock, K × real time
      seed: 0                     # sensor noise and cloth outlines
      lighting: {lux: 700, source: fluorescent}
      camera_server: {port: 0}    # 0 = an ephemeral port on 127.0.0.1
      items:                      # put on the belt at start-up
        - {cloth: 0, x_mm: -700, y_mm: -1500, theta_deg: 0}   # cloth = index into Table 1
      faults:                     # active from start-up (same format as --faults FILE)
        - {kind: camera_black, target: model, duration_s: 2.0}

A fault is ``kind`` (one of :data:`sim_backends.faults.KINDS`), an optional
``duration_s`` in plant seconds and any parameters of that kind (``target``,
``node``, ``code``, ``probability`` …).

>>> SimSection.model_validate({"faults": [{"kind": "camera_frozen", "target": "left"}]}).faults[0].params()
{'target': 'left'}
>>> from cellctl.config.loader import model_from_data
>>> model_from_data({"faults": [{"kind": "gremlins"}]}, SimSection, source="cell.sim.yaml")
Traceback (most recent call last):
...
cellctl.errors.ConfigError: cell.sim.yaml: faults[0].kind: unknown fault kind 'gremlins'; allowed: air_pressure_drop, camera_black, camera_frozen, can_bus_off, can_frame_loss, door_open, drive_fault, estop, heartbeat_lost, modbus_delay, modbus_disconnect, modbus_drop, modbus_exception, modbus_garbage, vacuum_leak (got 'gremlins')
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, field_validator

from cellctl.config.loader import load_yaml
from cellctl.errors import ConfigError
from sim_backends.faults import KINDS


OBSERVATION_JOINTS_DEG = (0.0, -26.462094564, 0.0, -66.157603236, -180.0, 87.380302199, 0.0)


class FaultSpec(BaseModel):
    """One fault to inject; extra keys are the fault's parameters."""

    model_config = ConfigDict(extra="allow", frozen=True)

    kind: str
    duration_s: float | None = Field(default=None, gt=0)

    @field_validator("kind")
    @classmethod
    def _known(cls, value: str) -> str:
        if value not in KINDS:
            raise ValueError(f"unknown fault kind {value!r}; allowed: {', '.join(sorted(KINDS))}")
        return value

    def params(self) -> dict[str, Any]:
        return dict(self.model_extra or {})


class ItemSpec(BaseModel):
    """One cloth put on the belt at start-up (world pose, mm and degrees)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    cloth: int = Field(ge=0, le=11, description="index into the 12 cloths of Table 1")
    x_mm: float = -700.0
    y_mm: float = -1500.0
    theta_deg: float = Field(default=0.0, ge=-180, le=180)
    id: str | None = None


class LightingSpec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    lux: float = Field(default=700.0, ge=10, le=5000)
    source: Literal["fluorescent", "led"] = "fluorescent"


class CameraServerSpec(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    port: int = Field(default=0, ge=0, le=65535)
    exposure_s: float = Field(default=0.004, gt=0, le=1)


class SimSection(BaseModel):
    """The ``sim:`` section (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    speed: float = Field(default=1.0, gt=0, le=1000)
    seed: int = Field(default=0, ge=0)
    lighting: LightingSpec = Field(default_factory=LightingSpec)
    camera_server: CameraServerSpec = Field(default_factory=CameraServerSpec)
    items: list[ItemSpec] = Field(default_factory=list)
    faults: list[FaultSpec] = Field(default_factory=list)
    # The hand cameras the frame server renders with (sim_backends.scene.camera_error):
    # none (the cameras file itself), realistic, or a seed of another draw of the error;
    # true_cameras: a cameras.yaml to render with instead (camera_error then must be none).
    camera_error: str | int = "none"
    true_cameras: str | None = None
    # SCHED_FIFO priority of the simulated drives' and plant's threads (0: the default
    # scheduler); they stand for hardware (sim_backends/realtime.py).
    hardware_priority: int = Field(default=0, ge=0, le=99)
    # The arm's joints at start-up (degrees, S1..W2).  Default: the hand at the
    # nominal observation pose over the pick station (flange at (-700, 0, 615)
    # pointing down: `cellctl kin ik --xyz=-700,0,615 --rpy 180,0,0`), so the
    # hand cameras see the belt from the first frame.  Straight up (all zero)
    # they would look at the ceiling and give black frames.
    arm_initial_deg: Annotated[list[float], Field(min_length=7, max_length=7)] = Field(
        default_factory=lambda: list(OBSERVATION_JOINTS_DEG)
    )

    @field_validator("camera_error", mode="before")
    @classmethod
    def _camera_error(cls, value: str | int) -> str | int:
        from sim_backends.scene.camera_error import error_seed

        error_seed(value)
        return value


_FAULT_LIST = TypeAdapter(list[FaultSpec])


def load_faults(path: str | Path) -> list[FaultSpec]:
    """A ``--faults FILE``: a YAML list of faults (or a mapping with a ``faults:`` list)."""
    from pydantic import ValidationError

    from cellctl.config.loader import format_validation_error

    data = load_yaml(path)
    if isinstance(data, dict) and "faults" in data:
        data = data["faults"]
    if data is None:
        return []
    if not isinstance(data, list):
        raise ConfigError(f"{path}: expected a list of faults, got {type(data).__name__}")
    try:
        return _FAULT_LIST.validate_python(data)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, str(path))) from err
