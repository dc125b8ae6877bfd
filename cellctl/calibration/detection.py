"""Finding the ChArUco board's corners in one image, to sub-pixel accuracy.

cv2.aruco.CharucoDetector finds the markers, interpolates the chessboard
corners between them by the markers' local homographies and refines each corner
on the chessboard saddle with cv2.cornerSubPix (a window sized by the corner
spacing).  On rendered boards (bench/calibration_accuracy.py scenes) that gives
0.06 px RMS against the true projections; a second cornerSubPix pass with a
fixed window did no better (0.06 px at a 3 px half-window, 0.15 px at 7 px,
where the window reaches the markers' edges), so none is made.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cellctl.calibration.board import BoardConfig

# Fewer corners than this do not fix a view's six pose parameters robustly.
MIN_CORNERS = 6


@dataclass(frozen=True)
class BoardDetection:
    """The corners found in one image: ``ids`` index the board's object points."""

    ids: np.ndarray            # (N,) int
    image_points: np.ndarray   # (N, 2) float64 pixels
    object_points: np.ndarray  # (N, 3) float64 mm in Σ_B

    def __len__(self) -> int:
        return int(self.ids.size)


class BoardDetector:
    """Detects one board in images; build once, call :meth:`detect` per image."""

    def __init__(self, board: BoardConfig) -> None:
        self.board = board
        self._detector = cv2.aruco.CharucoDetector(board.cv_board)

    def detect(self, image: np.ndarray) -> tuple[BoardDetection | None, str]:
        """The detection, or None and the reason (no markers, too few corners, corners on a line)."""
        grey = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        corners, ids, marker_corners, _ = self._detector.detectBoard(grey)
        if ids is None or len(ids) == 0:
            markers = 0 if marker_corners is None else len(marker_corners)
            return None, "board not found" if markers == 0 else f"{markers} markers but no chessboard corners"
        ids = ids.ravel().astype(int)
        if ids.size < MIN_CORNERS:
            return None, f"only {ids.size} corners found (need {MIN_CORNERS})"
        points = corners.reshape(-1, 2)
        objects = self.board.object_points[ids]
        centred = objects[:, :2] - objects[:, :2].mean(axis=0)
        if np.linalg.svd(centred, compute_uv=False)[-1] < 0.5 * self.board.square_mm:
            return None, "the corners found lie on one line"
        return BoardDetection(ids, points.astype(np.float64), objects), ""
