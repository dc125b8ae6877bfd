"""Hand-camera images → undistorted images at the working resolution (one ``cv2.remap``).

The recognizer scores thousands of poses per pair, each projecting hundreds
of dots.  Undistorting the *image* once (OpenCV's 5-coefficient model,
``cv2.initUndistortRectifyMap``) lets every pose project its dots by the
pinhole model alone, and taking the image at ``scale`` of its size (0.5: each
working pixel is the bilinear mean of a 2 × 2 block) makes every per-pixel
stage four times cheaper while the sub-pixel NCC keeps the accuracy.

Pixel centres are integers at both resolutions, so a full-resolution x maps
to (x + 0.5) · scale − 0.5.

>>> import numpy as np
>>> cam = PinholeCamera(np.array([[800., 0, 319.5], [0, 800, 239.5], [0, 0, 1]]), np.zeros(5), (640, 480))
>>> r = Rectifier(cam, 0.5)
>>> r.camera.image_size, r.camera.K[0].tolist()
((320, 240), [400.0, 0.0, 159.5])
>>> r(np.zeros((480, 640, 3), np.uint8)).shape
(240, 320, 3)
"""

from __future__ import annotations

import cv2
import numpy as np

from cellctl.vision.camera import PinholeCamera


class Rectifier:
    """Remaps one camera's images; :attr:`camera` is the distortion-free working camera."""

    def __init__(self, camera: PinholeCamera, scale: float) -> None:
        if not 0.0 < scale <= 1.0:
            raise ValueError(f"image scale must be in (0, 1], got {scale}")
        w, h = camera.image_size
        size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
        sx, sy = size[0] / w, size[1] / h
        K = np.asarray(camera.K, dtype=np.float64)
        K_work = np.array([[K[0, 0] * sx, 0.0, (K[0, 2] + 0.5) * sx - 0.5],
                           [0.0, K[1, 1] * sy, (K[1, 2] + 0.5) * sy - 0.5],
                           [0.0, 0.0, 1.0]])
        map_u, map_v = cv2.initUndistortRectifyMap(K, np.asarray(camera.dist, np.float64), None, K_work, size,
                                                   cv2.CV_32FC1)
        inside = (map_u >= -0.5) & (map_u < w - 0.5) & (map_v >= -0.5) & (map_v < h - 0.5)
        # Working pixels whose source lies outside the sensor see nothing (None: there are none).
        self.outside: np.ndarray | None = None if inside.all() else ~inside
        self._maps = cv2.convertMaps(map_u, map_v, cv2.CV_16SC2)  # fixed point: 2× faster remap
        self.scale = float(np.sqrt(sx * sy))
        self.source_size = (w, h)
        self.camera = PinholeCamera(K_work, np.zeros(5), size, camera.T_hand_cam)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        if (image.shape[1], image.shape[0]) != self.source_size:
            raise ValueError(f"image is {image.shape[1]}x{image.shape[0]}, the camera {self.source_size[0]}x"
                             f"{self.source_size[1]}")
        return cv2.remap(image, *self._maps, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def scaled_kernel(size_px: int, scale: float) -> int:
    """An odd kernel size at the working scale for one given in full-resolution pixels (0 stays 0).

    >>> [scaled_kernel(s, 0.5) for s in (0, 3, 5, 9, 15)]
    [0, 1, 3, 5, 7]
    """
    if size_px <= 0:
        return 0
    return 2 * int(round((size_px * scale - 1.0) / 2.0)) + 1
