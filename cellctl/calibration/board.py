"""The board file (``board.yaml``) of the calibration contract and its OpenCV board.

The board is the one ``cv2.aruco.CharucoBoard((squares_x, squares_y), square_mm,
marker_mm, dictionary)`` builds (default, non-legacy layout).  Σ_B is the frame
of its object points: origin at the outer corner of the first square, x along
``squares_x``, y along ``squares_y``, z = x × y; millimetres.

>>> board = BoardConfig.model_validate({"type": "charuco", "squares_x": 7, "squares_y": 5,
...     "square_mm": 40.0, "marker_mm": 30.0, "dictionary": "DICT_5X5_100"})
>>> board.object_points.shape, board.object_points[0].tolist()
((24, 3), [40.0, 40.0, 0.0])
>>> from cellctl.config.loader import model_from_data
>>> model_from_data({**board.model_dump(), "marker_mm": 45.0}, BoardConfig, source="board.yaml")
Traceback (most recent call last):
...
cellctl.errors.ConfigError: board.yaml: marker_mm: marker_mm (45.0) must be smaller than square_mm (40.0) (got 45.0)
"""

from __future__ import annotations

import math
from functools import cached_property
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationInfo, field_validator, model_validator

from cellctl.config.loader import load_model


def dictionary_names() -> list[str]:
    """Names of cv2.aruco's predefined dictionaries (DICT_4X4_50, …, DICT_APRILTAG_36h11)."""
    return sorted(name for name in dir(cv2.aruco) if name.startswith("DICT_") and isinstance(getattr(cv2.aruco, name), int))


class BoardConfig(BaseModel):
    """``board.yaml``: a ChArUco board of ``squares_x`` × ``squares_y`` squares."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    type: Literal["charuco"]
    squares_x: int = Field(ge=3, le=64)
    squares_y: int = Field(ge=3, le=64)
    square_mm: float = Field(gt=0, le=10000)
    marker_mm: float = Field(gt=0, le=10000)
    dictionary: str

    @field_validator("square_mm", "marker_mm")
    @classmethod
    def _finite(cls, value: float) -> float:
        if not math.isfinite(value):
            raise ValueError("must be a finite number")
        return value

    @field_validator("marker_mm")
    @classmethod
    def _marker_fits(cls, value: float, info: ValidationInfo) -> float:
        square = info.data.get("square_mm")
        if square is not None and value >= square:
            raise ValueError(f"marker_mm ({value}) must be smaller than square_mm ({square})")
        return value

    @field_validator("dictionary")
    @classmethod
    def _known_dictionary(cls, value: str) -> str:
        if value not in dictionary_names():
            raise ValueError(f"{value!r} is not a cv2.aruco predefined dictionary (e.g. DICT_5X5_100)")
        return value

    @model_validator(mode="after")
    def _enough_markers(self) -> "BoardConfig":
        needed = self.squares_x * self.squares_y // 2
        available = self.cv_dictionary.bytesList.shape[0]
        if needed > available:
            raise ValueError(f"dictionary: {self.dictionary} has {available} markers, "
                             f"a {self.squares_x} x {self.squares_y} board needs {needed}")
        return self

    @cached_property
    def cv_dictionary(self) -> "cv2.aruco.Dictionary":
        return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))

    @cached_property
    def cv_board(self) -> "cv2.aruco.CharucoBoard":
        """The OpenCV board (default layout, as the contract says)."""
        return cv2.aruco.CharucoBoard((self.squares_x, self.squares_y), self.square_mm, self.marker_mm,
                                      self.cv_dictionary)

    @cached_property
    def object_points(self) -> np.ndarray:
        """(N, 3) chessboard corners in Σ_B, indexed by ChArUco corner id."""
        return np.asarray(self.cv_board.getChessboardCorners(), np.float64).reshape(-1, 3)

    @property
    def corner_count(self) -> int:
        return (self.squares_x - 1) * (self.squares_y - 1)


def load_board(path: str | Path) -> BoardConfig:
    """Load ``board.yaml`` (size-bounded by the loader); a missing or malformed file is a
    ConfigError naming the key."""
    return load_model(path, BoardConfig)
