"""The bag's specular glints: small ones flattened (grey opening), larger ones masked.

They move with the viewpoint, so they never match between the model photo
and the hand cameras, nor between the two hand cameras.
"""

from __future__ import annotations

import cv2
import numpy as np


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
