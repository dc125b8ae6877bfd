"""The photo model of one item (dot sets, origin, belt colour) and its ``.npz`` file.

Saved with ``format_version``; another version, a file that is not a photo
model, or arrays the recognizer cannot use (shapes, dtypes, NaN/inf) →
:class:`~cellctl.errors.InputError`.  Pickles are never loaded.
"""

from __future__ import annotations

import json
import struct
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cellctl.errors import InputError

FORMAT_NAME = "cellctl-photomodel"
FORMAT_VERSION = 1


class ModelBuildSettings(BaseModel):
    """Thresholds of the model build; saved into the model file."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    hue_difference_deg: float = Field(25.0, gt=0, lt=180, description="item if |H − H̄_B| exceeds this (Fig. 4 c)")
    saturation_min: int = Field(40, ge=0, le=255, description="below this (0–255) a pixel's hue is unreliable")
    value_min_fraction: float = Field(
        0.2, ge=0, lt=1, description="below this fraction of the belt's value a pixel's hue is unreliable"
    )
    background_difference_fraction: float = Field(
        0.25, gt=0, lt=1, description="item pixels also differ from the background photo by this × belt value"
    )
    saturation_ratio: float = Field(0.45, gt=0, lt=1, description="item if S < ratio · belt S (grey/white cloth)")
    value_ratio: float = Field(0.35, gt=0, lt=1, description="item if V < ratio · belt V (black cloth, not a shadow)")
    nominal_thickness_mm: float = Field(20.0, ge=0, description="assumed thickness for the back-projection")
    n_inner: int = Field(2000, ge=16, description="about this many dots in S_in")
    n_outer: int = Field(800, ge=8, description="about this many dots in S_out")
    strip_gap_px: int = Field(4, ge=1, description="S_out starts this far outside the region")
    strip_width_px: int = Field(12, ge=2, description="width of the enveloping strip S_out")
    min_area_px: int = Field(400, ge=1, description="a smaller region means no item in the photo")
    hue_glint_size_px: int = Field(5, ge=0, description="glints smaller than this are removed before taking hues")
    glint_size_px: int = Field(9, ge=0, description="... and before taking the dots' colours (0: off)")
    glint_tophat_px: int = Field(15, ge=0, description="larger glints: white top-hat of this size, inpainted (0: off)")
    glint_fraction: float = Field(
        0.6, gt=0, description="a glint stands out of its surroundings by this × the belt's value (darkest channel)"
    )


@dataclass
class DotSet:
    """Dots of S_in or S_out: model-photo pixel, Σ_M position (mm) and colour."""

    uv: np.ndarray  # (N, 2) float32, pixel in the model photo
    position_mm: np.ndarray  # (N, 3) float32 in Σ_M, z = 0
    hue_deg: np.ndarray  # (N,) float32, 0–360
    chromatic: np.ndarray  # (N,) bool: saturation and value high enough for hue to mean something
    bgr: np.ndarray  # (N, 3) float32, from the slightly blurred photo (refinement score)

    def __len__(self) -> int:
        return len(self.uv)

    def subset(self, index: np.ndarray) -> "DotSet":
        return DotSet(self.uv[index], self.position_mm[index], self.hue_deg[index], self.chromatic[index], self.bgr[index])


@dataclass
class PhotoModel:
    inner: DotSet
    outer: DotSet
    origin_px: tuple[float, float]
    background_hue_deg: float
    background_bgr: tuple[float, float, float]
    belt_distance_mm: float
    nominal_thickness_mm: float
    mm_per_px: float
    outline_mm: np.ndarray  # (K, 3) float32: region contour in Σ_M, for drawing
    settings: ModelBuildSettings = field(default_factory=ModelBuildSettings)

    @property
    def area_mm2(self) -> float:
        return float(cv2.contourArea(self.outline_mm[:, :2].astype(np.float32)))

    def summary(self) -> dict:
        return {
            "origin_px": [round(self.origin_px[0], 2), round(self.origin_px[1], 2)],
            "n_inner": len(self.inner),
            "n_outer": len(self.outer),
            "background_hue_deg": round(self.background_hue_deg, 2),
            # OpenCV's 8-bit scale (0–179), for readers who think in cv2 units.
            "background_hue_opencv": round(self.background_hue_deg / 2.0, 2),
            "nominal_thickness_mm": self.nominal_thickness_mm,
            "mm_per_px": round(self.mm_per_px, 4),
            "area_mm2": round(self.area_mm2, 1),
            "chromatic_fraction": round(float(np.mean(self.inner.chromatic)), 3),
        }

    # -- file format ---------------------------------------------------------
    def save(self, path: str | Path) -> None:
        arrays = {}
        for name, dots in (("inner", self.inner), ("outer", self.outer)):
            for key in ("uv", "position_mm", "hue_deg", "chromatic", "bgr"):
                arrays[f"{name}_{key}"] = getattr(dots, key)
        meta = {
            "format": FORMAT_NAME,
            "format_version": FORMAT_VERSION,
            "origin_px": list(self.origin_px),
            "background_hue_deg": self.background_hue_deg,
            "background_bgr": list(self.background_bgr),
            "belt_distance_mm": self.belt_distance_mm,
            "nominal_thickness_mm": self.nominal_thickness_mm,
            "mm_per_px": self.mm_per_px,
            "settings": self.settings.model_dump(),
        }
        with open(path, "wb") as fh:
            np.savez_compressed(fh, meta=np.array(json.dumps(meta)), outline_mm=self.outline_mm, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> "PhotoModel":
        path = Path(path)
        try:
            with open(path, "rb") as fh:
                magic = fh.read(4)
        except FileNotFoundError as err:
            raise InputError(f"{path}: model file not found") from err
        except OSError as err:
            raise InputError(f"{path}: cannot read the model file ({err.strerror or err})") from err
        if magic != b"PK\x03\x04":  # .npz is a zip archive
            raise InputError(f"{path}: not a photo model file (not an .npz archive)")
        try:
            with np.load(path, allow_pickle=False) as data:
                files = {key: data[key] for key in data.files}
        except FileNotFoundError as err:
            raise InputError(f"{path}: model file not found") from err
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error, struct.error,
                NotImplementedError, RuntimeError) as err:  # damaged zip members
            raise InputError(f"{path}: not a photo model file (.npz): {type(err).__name__}: {_one_line(err)}") from err
        if not isinstance(files, dict) or "meta" not in files:
            raise InputError(f"{path}: not a photo model file (no 'meta' entry)")
        try:
            meta = json.loads(str(files["meta"]))
        except (TypeError, ValueError) as err:
            raise InputError(f"{path}: photo model metadata is unreadable") from err
        if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
            raise InputError(f"{path}: not a photo model file (format {meta.get('format') if isinstance(meta, dict) else None!r})")
        version = meta.get("format_version")
        if version != FORMAT_VERSION:
            raise InputError(
                f"{path}: photo model format version {version!r}, this cellctl reads version {FORMAT_VERSION}; "
                "rebuild it with 'cellctl model build'"
            )
        try:
            sets = []
            for name in ("inner", "outer"):
                sets.append(
                    DotSet(*(files[f"{name}_{key}"] for key in ("uv", "position_mm", "hue_deg", "chromatic", "bgr")))
                )
            model = cls(
                inner=sets[0],
                outer=sets[1],
                origin_px=tuple(float(v) for v in meta["origin_px"]),
                background_hue_deg=float(meta["background_hue_deg"]),
                background_bgr=tuple(float(v) for v in meta["background_bgr"]),
                belt_distance_mm=float(meta["belt_distance_mm"]),
                nominal_thickness_mm=float(meta["nominal_thickness_mm"]),
                mm_per_px=float(meta["mm_per_px"]),
                outline_mm=files["outline_mm"],
                settings=ModelBuildSettings.model_validate(meta["settings"]),
            )
        except (KeyError, TypeError, ValueError, OverflowError) as err:
            raise InputError(f"{path}: photo model file is incomplete or damaged ({_one_line(err)})") from err
        problem = _model_problem(model)
        if problem:
            raise InputError(f"{path}: photo model file is damaged: {problem}")
        return model


def _one_line(err: Exception) -> str:
    """An exception's text on one line (pydantic's spans several, with a URL)."""
    lines = [line.strip() for line in str(err).splitlines() if "errors.pydantic.dev" not in line]
    return "; ".join(line for line in lines if line)[:200]


_DOT_WIDTHS = {"uv": 2, "position_mm": 3, "hue_deg": None, "chromatic": None, "bgr": 3}


def _model_problem(model: PhotoModel) -> str | None:
    """What makes a loaded model unusable for the recognizer (shapes, dtypes,
    NaN/inf), or None.  ``np.load`` checks none of it."""
    for name, dots, minimum in (("inner", model.inner, 1), ("outer", model.outer, 0)):
        count = len(dots.uv) if isinstance(dots.uv, np.ndarray) and dots.uv.ndim else -1
        if count < minimum:
            return f"{name}_uv holds no dots"
        for key, width in _DOT_WIDTHS.items():
            value = getattr(dots, key)
            shape = (count,) if width is None else (count, width)
            if not isinstance(value, np.ndarray) or value.shape != shape:
                return f"{name}_{key} has shape {list(getattr(value, 'shape', []))}, expected {list(shape)}"
            if key == "chromatic":
                if value.dtype != np.bool_:
                    return f"{name}_chromatic is {value.dtype}, expected bool"
            elif value.dtype.kind != "f" or not np.all(np.isfinite(value)):
                return f"{name}_{key} must hold finite floats (is {value.dtype})"
    outline = model.outline_mm
    if (not isinstance(outline, np.ndarray) or outline.ndim != 2 or outline.shape[1] != 3
            or outline.dtype.kind != "f" or not np.all(np.isfinite(outline))):
        return f"outline_mm must be finite floats of shape (K, 3), got {list(getattr(outline, 'shape', []))}"
    numbers = [*model.origin_px, model.background_hue_deg, *model.background_bgr, model.belt_distance_mm,
               model.nominal_thickness_mm, model.mm_per_px]
    if len(model.origin_px) != 2 or len(model.background_bgr) != 3 or not np.all(np.isfinite(numbers)):
        return "origin_px, background_hue_deg, background_bgr, distances and scale must be finite numbers"
    if model.belt_distance_mm <= 0 or model.mm_per_px <= 0:
        return "belt_distance_mm and mm_per_px must be positive"
    return None
