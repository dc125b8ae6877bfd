"""The belt and the item in the entry camera's photos (§3.2 of the cloth paper, Fig. 4).

The belt: saturated pixels near its hue, in the brighter value cluster (the
conveyor frame is green too, but darker).  The item: hue differs from the
belt's, or (where hue is unreliable) much less saturated or much darker than
the belt, and only where the photo differs from the background photo.
"""

from __future__ import annotations

import cv2
import numpy as np

from cellctl.errors import InputError
from cellctl.vision.hue import circular_difference_deg, circular_mean_deg, hue_degrees
from cellctl.vision.model_file import ModelBuildSettings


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
