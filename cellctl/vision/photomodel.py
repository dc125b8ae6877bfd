"""The photo model of one item (§3.2 of the cloth paper, ``000_…``, Fig. 4).

From the entry camera's photo of the empty belt and its photo of the item:

1. mean background hue H̄_B — a *circular* mean (hue is an angle; OpenCV's
   8-bit hue is 0–179, i.e. degrees / 2; this module works in degrees 0–360);
2. the item region: a pixel belongs to the item when its hue differs from H̄_B
   (Fig. 4 c) *or*, where hue is unreliable, when it is much less saturated or
   much darker than the belt (a grey, white or black cloth on a green belt) —
   and only where the photo differs from the background photo (the static
   conveyor frame is no item).  Shadows on the belt keep hue and saturation and
   are not taken.  Value thresholds are fractions of the belt's value (fixed
   exposure, 100–1300 lx).  Then opening/closing, the largest component and
   hole filling;
3. S_in: dots on a grid over the region (eroded a little, so no dot mixes cloth
   and belt); S_out: dots on the same kind of grid in the "enveloping strip"
   between ``strip_gap_px`` and ``strip_gap_px + strip_width_px`` outside it;
4. each dot's hue and colour come from the photo after a grey opening that
   removes the bag's specular glints (they move with the viewpoint);
5. each dot's position in Σ_M: the pixel is undistorted and back-projected onto
   the top-surface plane at ``belt_distance_mm − nominal_thickness_mm`` (the
   thickness is unknown; the recognizer searches the resulting ≤ 5 % scale
   error), minus the point at ``origin_px`` (centroid of S_in); z = 0.

Saved as ``.npz`` with ``format_version``; another version or a file that is
not a photo model → :class:`~cellctl.errors.InputError`.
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
from cellctl.vision.camera import PinholeCamera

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
                NotImplementedError, RuntimeError) as err:  # damaged zip members (found by tests/fuzz)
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
    NaN/inf), or None.  ``np.load`` checks none of it (found by tests/fuzz)."""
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


# -- helpers -------------------------------------------------------------------
def hue_degrees(hsv: np.ndarray) -> np.ndarray:
    """OpenCV 8-bit hue (0–179) → degrees (0–358) as float32."""
    return hsv[..., 0].astype(np.float32) * 2.0


def circular_difference_deg(a: np.ndarray, b: np.ndarray | float) -> np.ndarray:
    """|a − b| on the hue circle, in [0, 180].

    >>> float(circular_difference_deg(np.float32(350.0), 10.0))
    20.0
    """
    d = np.abs(np.asarray(a, dtype=np.float32) - np.float32(b)) % 360.0
    return np.minimum(d, 360.0 - d)


def circular_mean_deg(hue_deg: np.ndarray) -> float:
    """Mean of angles (degrees): atan2 of the mean unit vector.

    >>> round(circular_mean_deg(np.array([350.0, 10.0])), 6) % 360
    0.0
    """
    rad = np.radians(np.asarray(hue_deg, dtype=np.float64))
    return float(np.degrees(np.arctan2(np.sin(rad).mean(), np.cos(rad).mean())) % 360.0)


def remove_glints(image: np.ndarray, size_px: int = 5) -> np.ndarray:
    """Grey opening: small bright specks (the bag's specular glints, which move
    with the viewpoint and so never match between cameras) are flattened to
    their surroundings; larger structures stay."""
    if size_px <= 1:
        return image
    # A square (separable, 10× faster than a disc of 9 on three channels).
    return cv2.morphologyEx(image, cv2.MORPH_OPEN, np.ones((size_px, size_px), np.uint8))


def glint_mask(image: np.ndarray, belt_value_dn: float, size_px: int = 15, fraction: float = 0.6,
               dilation_px: int = 5) -> np.ndarray:
    """uint8 mask (0/255) of the bag's larger glints: where the *darkest*
    channel stands out of a ``size_px`` grey opening by ``fraction`` × the
    belt's value.  A lamp's reflection is white (all channels high) and
    narrow; a coloured print is dark in at least one channel, and wide
    light areas survive the opening.  Slightly dilated: the glints' rims are
    blurred into the cloth."""
    if size_px <= 1:
        return np.zeros(image.shape[:2], np.uint8)
    # Square kernels: OpenCV runs them separably, 7× faster than a disc of 15.
    tophat = cv2.morphologyEx(darkest_channel(image), cv2.MORPH_TOPHAT, np.ones((size_px, size_px), np.uint8))
    _, mask = cv2.threshold(tophat, fraction * belt_value_dn, 255, cv2.THRESH_BINARY)
    return cv2.dilate(mask, np.ones((dilation_px, dilation_px), np.uint8)) if dilation_px > 1 else mask


def darkest_channel(image: np.ndarray) -> np.ndarray:
    """min(B, G, R) per pixel of a uint8 BGR image (H, W).

    A 1×3 erosion of the rows seen as (H, 3W): its column 3k + 1 is the minimum
    of pixel k's three channels (50× faster than ``image.min(axis=2)``).

    >>> darkest_channel(np.array([[[9, 3, 7], [1, 8, 5]]], np.uint8)).tolist()
    [[3, 1]]
    """
    h, w = image.shape[:2]
    rows = np.ascontiguousarray(image).reshape(h, 3 * w)
    return np.ascontiguousarray(cv2.erode(rows, np.ones((1, 3), np.uint8))[:, 1::3])


def check_image(image: np.ndarray | None, name: str) -> np.ndarray:
    if image is None or not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise InputError(f"{name}: not an 8-bit image")
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"{name}: expected a 3-channel BGR image, got shape {list(image.shape)}")
    return image


def belt_mask(hsv: np.ndarray, background_hue_deg: float | None, saturation_min: int) -> np.ndarray:
    """Pixels of the belt proper: saturated, near H̄_B when known, and in the
    brighter of the two value clusters (Otsu) when the darker one is big — the
    conveyor frame beside the belt is green too but much darker, and in the
    wide entry camera it can cover half the picture."""
    candidates = hsv[..., 1] >= saturation_min
    if background_hue_deg is not None:
        near = circular_difference_deg(np.arange(180, dtype=np.float32) * 2.0, background_hue_deg) <= 30.0
        candidates &= near[hsv[..., 0]]
    values = hsv[..., 2][candidates]
    if values.size >= 64:
        split, _ = cv2.threshold(values.reshape(-1, 1), 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        dark, light = values[values <= split], values[values > split]
        # Two clusters only when they are well apart (frame ≈ 1/3 of the belt's value).
        if dark.size and light.size >= 0.2 * values.size and np.median(dark) < 0.6 * np.median(light):
            return candidates & (hsv[..., 2] > split)
    return candidates


def belt_value(hsv: np.ndarray, background_hue_deg: float | None, saturation_min: int) -> float:
    """Median value (0–255) of the belt's pixels (:func:`belt_mask`).

    Thresholds on value are fractions of this, so that the same settings work
    from 100 to 1300 lx with a fixed exposure.  Every 4th pixel in each
    direction is plenty for a median and 16 times cheaper."""
    sample = np.ascontiguousarray(hsv[::4, ::4])
    values = sample[..., 2][belt_mask(sample, background_hue_deg, saturation_min)]
    if values.size < 0.01 * sample[..., 2].size:
        return float(max(np.median(sample[..., 2]), 1.0))
    return float(max(np.median(values), 1.0))


def background_statistics(background_bgr: np.ndarray, settings: ModelBuildSettings) -> dict:
    """H̄_B (circular mean over the belt's pixels), belt S and V, mean colour."""
    hsv = cv2.cvtColor(background_bgr, cv2.COLOR_BGR2HSV)
    saturated = hsv[..., 1] >= settings.saturation_min
    if saturated.mean() < 0.2:
        raise InputError(
            "background photo: the belt has no reliable hue (most pixels are grey, dark or washed out); "
            "the photo model needs a coloured belt"
        )
    first_guess = circular_mean_deg(hue_degrees(hsv)[saturated])
    belt = belt_mask(hsv, first_guess, settings.saturation_min)
    hue = circular_mean_deg(hue_degrees(hsv)[belt])
    belt = belt_mask(hsv, hue, settings.saturation_min)
    return {
        "hue_deg": hue,
        "saturation": float(np.median(hsv[..., 1][belt])),
        "value": float(max(np.median(hsv[..., 2][belt]), 1.0)),
        "bgr": tuple(float(c) for c in background_bgr[belt].mean(axis=0)),
    }


def segment_item(item_bgr: np.ndarray, background_bgr: np.ndarray, background: dict,
                 settings: ModelBuildSettings) -> np.ndarray:
    """The item region (uint8 mask 0/255) of the entry camera's photo."""
    blurred = cv2.GaussianBlur(item_bgr, (5, 5), 0)
    hsv = cv2.cvtColor(blurred, cv2.COLOR_BGR2HSV)
    s, v = hsv[..., 1].astype(np.float32), hsv[..., 2].astype(np.float32)
    chromatic = (s >= settings.saturation_min) & (v >= settings.value_min_fraction * background["value"])
    hue_differs = chromatic & (circular_difference_deg(hue_degrees(hsv), background["hue_deg"]) > settings.hue_difference_deg)
    greyish = s < settings.saturation_ratio * background["saturation"]
    dark = v < settings.value_ratio * background["value"]
    # Only where the photo differs from the empty belt: the static conveyor
    # frame (dark, greyish) is not an item; nor is a shadow (hue and
    # saturation of the belt, only darker).
    difference = cv2.absdiff(blurred, cv2.GaussianBlur(background_bgr, (5, 5), 0)).max(axis=2)
    changed = difference > settings.background_difference_fraction * background["value"]
    mask = (((hue_differs | greyish | dark) & changed).astype(np.uint8)) * 255
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9)))
    count, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    if count <= 1:
        raise InputError("item photo: no item found on the belt (nothing differs from the background)")
    largest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    if stats[largest, cv2.CC_STAT_AREA] < settings.min_area_px:
        raise InputError(
            f"item photo: no item found on the belt (largest region {stats[largest, cv2.CC_STAT_AREA]} px "
            f"< {settings.min_area_px} px)"
        )
    region = (labels == largest).astype(np.uint8) * 255
    # Fill holes: everything inside the region's outer contour.
    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    filled = np.zeros_like(region)
    cv2.drawContours(filled, contours, -1, 255, thickness=cv2.FILLED)
    return filled


def _grid_points(mask: np.ndarray, target: int) -> np.ndarray:
    """Pixel centres (N, 2) of a square grid over ``mask`` with about ``target`` points."""
    area = int(np.count_nonzero(mask))
    if area == 0:
        return np.zeros((0, 2), np.float32)
    step = max(1.0, float(np.sqrt(area / target)))
    h, w = mask.shape
    us = np.arange(step / 2, w, step)
    vs = np.arange(step / 2, h, step)
    uu, vv = np.meshgrid(us, vs)
    ui, vi = np.round(uu).astype(int).clip(0, w - 1), np.round(vv).astype(int).clip(0, h - 1)
    keep = mask[vi, ui] > 0
    return np.column_stack([ui[keep], vi[keep]]).astype(np.float32)


def build_photo_model(
    background_bgr: np.ndarray,
    item_bgr: np.ndarray,
    model_camera: PinholeCamera,
    belt_distance_mm: float,
    settings: ModelBuildSettings | None = None,
) -> PhotoModel:
    """Build S_in and S_out from the entry camera's two photos (§3.2, Fig. 4)."""
    settings = settings or ModelBuildSettings()
    background_bgr = check_image(background_bgr, "background photo")
    item_bgr = check_image(item_bgr, "item photo")
    if background_bgr.shape != item_bgr.shape:
        raise InputError(
            f"background photo is {background_bgr.shape[1]}x{background_bgr.shape[0]} but the item photo is "
            f"{item_bgr.shape[1]}x{item_bgr.shape[0]}; both must come from the model camera"
        )
    w, h = model_camera.image_size
    if (item_bgr.shape[1], item_bgr.shape[0]) != (w, h):
        raise InputError(
            f"item photo is {item_bgr.shape[1]}x{item_bgr.shape[0]} but cameras.yaml model.image_size is {w}x{h}"
        )
    depth_mm = belt_distance_mm - settings.nominal_thickness_mm
    if depth_mm <= 0:
        raise InputError("nominal thickness is larger than belt_distance_mm")

    background = background_statistics(background_bgr, settings)
    region = segment_item(item_bgr, background_bgr, background, settings)
    inner_mask = cv2.erode(region, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
    near = cv2.dilate(region, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * settings.strip_gap_px + 1,) * 2))
    far_size = 2 * (settings.strip_gap_px + settings.strip_width_px) + 1
    far = cv2.dilate(region, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (far_size, far_size)))
    strip = cv2.subtract(far, near)
    inner_uv = _grid_points(inner_mask, settings.n_inner)
    outer_uv = _grid_points(strip, settings.n_outer)
    if len(inner_uv) < 16:
        raise InputError(f"item photo: the item region is too small for a model ({len(inner_uv)} inner dots)")

    origin_px = inner_uv.mean(axis=0)
    origin_cam = model_camera.back_project_to_depth(origin_px[None], depth_mm)[0]
    # Glints too large for the opening are filled from the cloth around them:
    # they sit elsewhere in the hand images, and on a plain cloth they would be
    # most of the colour variance the refinement's NCC correlates.
    glints = glint_mask(item_bgr, background["value"], settings.glint_tophat_px, settings.glint_fraction)
    glints &= cv2.dilate(region, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (9, 9)))
    clean = cv2.inpaint(item_bgr, glints, 5, cv2.INPAINT_TELEA) if glints.any() else item_bgr
    blurred = cv2.GaussianBlur(remove_glints(clean, settings.glint_size_px), (0, 0), 1.5)
    hsv = cv2.cvtColor(cv2.GaussianBlur(remove_glints(clean, settings.hue_glint_size_px), (0, 0), 1.5),
                       cv2.COLOR_BGR2HSV)

    def dots(uv: np.ndarray) -> DotSet:
        ui, vi = uv[:, 0].astype(int), uv[:, 1].astype(int)
        position = model_camera.back_project_to_depth(uv, depth_mm) - origin_cam
        position[:, 2] = 0.0  # the top surface is z = 0 of Σ_M (vision contract)
        pix = hsv[vi, ui]
        return DotSet(
            uv=uv.astype(np.float32),
            position_mm=position.astype(np.float32),
            hue_deg=pix[:, 0].astype(np.float32) * 2.0,
            chromatic=(pix[:, 1] >= settings.saturation_min)
            & (pix[:, 2] >= settings.value_min_fraction * background["value"]),
            bgr=blurred[vi, ui].astype(np.float32),
        )

    contours, _ = cv2.findContours(region, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    contour = max(contours, key=cv2.contourArea).reshape(-1, 2).astype(np.float64)
    outline = model_camera.back_project_to_depth(contour, depth_mm) - origin_cam
    outline[:, 2] = 0.0
    fx, fy = model_camera.K[0, 0], model_camera.K[1, 1]
    return PhotoModel(
        inner=dots(inner_uv),
        outer=dots(outer_uv),
        origin_px=(float(origin_px[0]), float(origin_px[1])),
        background_hue_deg=background["hue_deg"],
        background_bgr=background["bgr"],
        belt_distance_mm=float(belt_distance_mm),
        nominal_thickness_mm=settings.nominal_thickness_mm,
        mm_per_px=float(depth_mm * 2.0 / (fx + fy)),
        outline_mm=outline.astype(np.float32),
        settings=settings,
    )
