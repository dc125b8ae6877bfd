"""What a real camera adds after the optics: motion blur and (M)JPEG compression.

>>> import numpy as np
>>> image = np.zeros((40, 40, 3), np.uint8); image[20, 20] = 255
>>> k = motion_kernel(3.0, 0.0)
>>> [round(float(v), 2) for v in k.sum(axis=0)], [round(float(v), 2) for v in k.sum(axis=1)]
([0.04, 0.29, 0.33, 0.29, 0.04], [0.0, 0.0, 1.0, 0.0, 0.0])
>>> smeared = motion_blur(image, 3.0, 90.0)
>>> int((smeared[:, 20, 0] > 0).sum()), int((smeared[20, :, 0] > 0).sum())
(5, 1)
>>> jpeg(image, 80).shape
(40, 40, 3)
"""

from __future__ import annotations

import cv2
import numpy as np

_SAMPLES = 64


def motion_kernel(length_px: float, angle_deg: float) -> np.ndarray:
    """A normalised kernel: a point moved uniformly along a segment of
    ``length_px`` centred on it, at ``angle_deg`` (0: along image u), each of
    64 positions along it spread bilinearly over the four pixels around it."""
    if length_px <= 0:
        raise ValueError(f"motion blur length must be positive, got {length_px}")
    size = 2 * int(np.ceil(length_px / 2.0)) + 1
    kernel = np.zeros((size, size), np.float64)
    centre = (size - 1) / 2.0
    t = (np.arange(_SAMPLES) + 0.5) / _SAMPLES - 0.5  # along the path, −½ … ½
    reach = float(length_px)  # the image moved by length_px during the exposure
    xs = centre + t * reach * np.cos(np.radians(angle_deg))
    ys = centre + t * reach * np.sin(np.radians(angle_deg))
    x0, y0 = np.floor(xs).astype(int), np.floor(ys).astype(int)
    fx, fy = xs - x0, ys - y0
    for dx, dy, weight in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
        np.add.at(kernel, (np.clip(y0 + dy, 0, size - 1), np.clip(x0 + dx, 0, size - 1)), weight)
    return (kernel / kernel.sum()).astype(np.float32)


def motion_blur(image: np.ndarray, length_px: float, angle_deg: float) -> np.ndarray:
    """The image smeared along a straight path of ``length_px`` (the hand or the belt moving
    during the exposure)."""
    return cv2.filter2D(image, -1, motion_kernel(length_px, angle_deg), borderType=cv2.BORDER_REPLICATE)


def jpeg(image: np.ndarray, quality: int = 80) -> np.ndarray:
    """The image after a JPEG round trip (cameras that deliver MJPEG)."""
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return cv2.imdecode(data, cv2.IMREAD_COLOR)
