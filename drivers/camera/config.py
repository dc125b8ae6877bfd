"""The ``cameras:`` section of the cell configuration.

It names the calibration file of the vision contract (``cameras.yaml``: K,
distortion, image sizes, ``T_hand_cam``), the flange → hand transform of the
camera rig, and per camera how to reach it::

    cameras:
      calibration: cameras.yaml          # relative to the cell config file
      T_flange_hand: [[1,0,0,0],[0,1,0,0],[0,0,1,100],[0,0,0,1]]
      pair_max_skew_s: 0.005
      devices:
        model: {backend: sim, source: "http://127.0.0.1:8081"}
        left:  {backend: opencv, source: /dev/video0, exposure_s: 0.004}
        right: {backend: opencv, source: /dev/video1}

``source`` for the ``sim`` backend may be ``auto``: ``cellctl sim serve``
prints the frame server's URL and the tools that start the cell fill it in.

>>> section = CamerasSection.model_validate({"devices": {"left": {"backend": "opencv", "source": "0"}}})
>>> section.devices["left"].timeout_s, float(section.T_flange_hand_array[2, 3])
(2.0, 100.0)
>>> from drivers.validation import validate_config
>>> validate_config({"devices": {"top": {"backend": "sim", "source": "auto"}}}, CamerasSection, source="cell.yaml")
Traceback (most recent call last):
...
drivers.errors.DriverConfigError: cell.yaml: devices: unknown camera 'top'; allowed: left, model, right
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

CAMERA_NAMES = ("model", "left", "right")

# Default rig: Σ_H origin 100 mm beyond the flange along flange z, axes = flange
# axes (the kinematics engineer's default tool transform, config/arm.yaml).
DEFAULT_T_FLANGE_HAND = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 100.0], [0.0, 0.0, 0.0, 1.0]]


class CameraDeviceConfig(BaseModel):
    """How to reach one camera."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    backend: Literal["opencv", "sim"]
    source: str = Field(min_length=1, description="device index, /dev/videoN, file, URL; sim: frame server URL or 'auto'")
    timeout_s: float = Field(default=2.0, gt=0, le=60)
    open_timeout_s: float = Field(default=5.0, gt=0, le=120)
    exposure_s: float | None = Field(default=None, gt=0, le=10)
    loop: bool = True  # video files rewind at their end
    bad_frame: Literal["raise", "flag"] = "raise"
    black_mean_max: float = Field(default=3.0, ge=0, le=255)
    black_peak_max: float = Field(default=12.0, ge=0, le=255)


def _check_transform(value: list[list[float]]) -> list[list[float]]:
    T = np.asarray(value, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"must be 4x4, got shape {list(T.shape)}")
    if not np.all(np.isfinite(T)) or not np.allclose(T[3], [0, 0, 0, 1]):
        raise ValueError("must hold finite numbers with last row [0, 0, 0, 1]")
    R = T[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise ValueError("rotation is not a proper orthonormal matrix")
    return value


class CamerasSection(BaseModel):
    """The ``cameras:`` section (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    calibration: Path = Path("cameras.yaml")
    T_flange_hand: list[list[float]] = Field(default_factory=lambda: [row[:] for row in DEFAULT_T_FLANGE_HAND])
    pair_max_skew_s: Annotated[float, Field(gt=0)] | None = 0.005
    devices: dict[str, CameraDeviceConfig] = Field(default_factory=dict)

    @field_validator("T_flange_hand")
    @classmethod
    def _transform(cls, v: list[list[float]]) -> list[list[float]]:
        return _check_transform(v)

    @field_validator("devices")
    @classmethod
    def _names(cls, v: dict[str, CameraDeviceConfig]) -> dict[str, CameraDeviceConfig]:
        unknown = sorted(set(v) - set(CAMERA_NAMES))
        if unknown:
            raise ValueError(f"unknown camera {unknown[0]!r}; allowed: {', '.join(sorted(CAMERA_NAMES))}")
        return v

    @property
    def T_flange_hand_array(self) -> np.ndarray:
        return np.asarray(self.T_flange_hand, dtype=float)

    def calibration_path(self, config_file: str | Path | None) -> Path:
        """``calibration`` resolved relative to the cell config file's folder."""
        if self.calibration.is_absolute() or config_file is None:
            return self.calibration
        return Path(config_file).resolve().parent / self.calibration
