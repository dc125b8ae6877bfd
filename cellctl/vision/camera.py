"""Pinhole cameras with OpenCV's 5-coefficient distortion, vectorized over poses.

:func:`project` maps model points (N, 3) through M poses at once, which is what
the GA needs (one numpy call per generation instead of M cv2.projectPoints).
The distortion polynomial is OpenCV's (k1, k2, p1, p2, k3)::

    r² = x² + y²,  radial = 1 + k1 r² + k2 r⁴ + k3 r⁶
    x' = x·radial + 2 p1 x y + p2 (r² + 2 x²)
    y' = y·radial + p1 (r² + 2 y²) + 2 p2 x y
    u = fx x' + cx,  v = fy y' + cy    (skew K[0][1] ignored, as cv2.projectPoints does)

>>> import numpy as np
>>> cam = PinholeCamera(np.array([[800., 0, 320], [0, 800, 240], [0, 0, 1]]), np.zeros(5), (640, 480))
>>> uv, visible = cam.project(np.array([[0., 0, 0]]), np.array([[[1., 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 500], [0, 0, 0, 1]]]))
>>> uv.round(3).tolist(), visible.tolist()
([[[320.0, 240.0]]], [[True]])
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

# Points closer than this to the camera plane are "behind" it: their
# projection is meaningless, so they are reported invisible.
_MIN_DEPTH_MM = 1.0


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics ``K`` (3×3), ``dist`` (k1, k2, p1, p2, k3), ``image_size`` (w, h)
    and, for a hand camera, ``T_hand_cam`` (p_H = T_hand_cam · p_cam)."""

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]
    T_hand_cam: np.ndarray = field(default_factory=lambda: np.eye(4))

    @classmethod
    def from_config(cls, cfg) -> "PinholeCamera":
        """From a ``ModelCameraConfig`` or ``StereoCameraConfig`` of cellctl.config.cameras."""
        T = cfg.T_hand_cam_array if hasattr(cfg, "T_hand_cam_array") else np.eye(4)
        return cls(cfg.K_array, cfg.dist_array, (cfg.width, cfg.height), T)

    @property
    def T_cam_hand(self) -> np.ndarray:
        return np.linalg.inv(self.T_hand_cam)

    def distort_normalized(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Apply the distortion polynomial to normalized coordinates x = X/Z, y = Y/Z."""
        k1, k2, p1, p2, k3 = self._coefficients
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        two_xy = 2.0 * x * y
        xd = x * radial + p1 * two_xy + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + p2 * two_xy
        return xd, yd

    @property
    def _distorted(self) -> bool:
        return bool(np.any(np.asarray(self.dist) != 0))

    @property
    def _coefficients(self) -> tuple[float, ...]:
        return tuple(float(c) for c in self.dist)

    def _pixels(self, X: np.ndarray, Y: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        in_front = Z > _MIN_DEPTH_MM
        inverse = 1.0 / np.where(in_front, Z, _MIN_DEPTH_MM)
        if self._distorted:
            xd, yd = self.distort_normalized(X * inverse, Y * inverse)
        else:  # an undistorted (rectified) image: the pinhole alone
            xd, yd = X * inverse, Y * inverse
        K = self.K
        u = xd * K[0, 0] + K[0, 2]
        v = yd * K[1, 1] + K[1, 2]
        w, h = self.image_size
        # Pixel centres are integers (OpenCV); the image spans [-0.5, w - 0.5).
        visible = in_front & (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)
        return u, v, visible

    def project_camera_points(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (..., 2) and visibility (...) of points already in the camera frame (..., 3)."""
        u, v, visible = self._pixels(points_cam[..., 0], points_cam[..., 1], points_cam[..., 2])
        return np.stack([u, v], axis=-1), visible

    def project_uv(self, points_model: np.ndarray, T_cam_model: np.ndarray):
        """Like :meth:`project` but returns u (M, N), v (M, N), visible (M, N) (no stacking)."""
        points_model = np.asarray(points_model)
        T = np.asarray(T_cam_model)
        if T.ndim == 2:
            T = T[None]
        # float32 is ample for pixels (eps 6e-5 at 1e3) and twice as fast.
        dtype = np.float32 if points_model.dtype == np.float32 else np.float64
        R = T[:, :3, :3].astype(dtype)
        t = T[:, :3, 3].astype(dtype)
        # (M,3,3) @ (3,N) -> (M,3,N): rows are X, Y, Z.
        cam = np.matmul(R, points_model.T.astype(dtype, copy=False)) + t[:, :, None]
        return self._pixels(cam[:, 0], cam[:, 1], cam[:, 2])

    def project(self, points_model: np.ndarray, T_cam_model: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project ``points_model`` (N, 3) through poses ``T_cam_model`` (M, 4, 4).

        Returns pixels (M, N, 2) and visibility (M, N): in front of the camera
        and inside the image.  One vectorized call for all M poses.
        """
        u, v, visible = self.project_uv(points_model, T_cam_model)
        return np.stack([u, v], axis=-1), visible

    def undistort_pixels(self, uv: np.ndarray) -> np.ndarray:
        """Normalized coordinates (N, 2) of distorted pixels (N, 2) (cv2.undistortPoints)."""
        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        return cv2.undistortPoints(pts, self.K, self.dist).reshape(-1, 2)

    def back_project_to_depth(self, uv: np.ndarray, depth_mm: float) -> np.ndarray:
        """Camera-frame points (N, 3) of pixels ``uv`` on the plane Z = depth_mm."""
        xy = self.undistort_pixels(uv) * depth_mm
        return np.column_stack([xy, np.full(len(xy), depth_mm)])
