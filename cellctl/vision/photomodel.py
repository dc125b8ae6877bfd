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

The model and its ``.npz`` file: :mod:`cellctl.vision.model_file`; hue
helpers: :mod:`cellctl.vision.hue`; glints: :mod:`cellctl.vision.glints`;
belt and item regions: :mod:`cellctl.vision.segmentation`.
"""

from __future__ import annotations

import cv2
import numpy as np

from cellctl.errors import InputError
from cellctl.vision.camera import PinholeCamera
from cellctl.vision.glints import glint_mask, remove_glints
from cellctl.vision.model_file import FORMAT_VERSION, DotSet, ModelBuildSettings, PhotoModel
from cellctl.vision.segmentation import background_statistics, segment_item

__all__ = ["FORMAT_VERSION", "DotSet", "ModelBuildSettings", "PhotoModel", "build_photo_model", "check_image"]


def check_image(image: np.ndarray | None, name: str) -> np.ndarray:
    if image is None or not isinstance(image, np.ndarray) or image.dtype != np.uint8:
        raise InputError(f"{name}: not an 8-bit image")
    if image.ndim != 3 or image.shape[2] != 3:
        raise InputError(f"{name}: expected a 3-channel BGR image, got shape {list(image.shape)}")
    return image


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
