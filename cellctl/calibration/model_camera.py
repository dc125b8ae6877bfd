"""Calibrating the entry (model) camera: its intrinsics and ``belt_distance_mm``.

The model camera looks straight down at the belt (vision contract).  Views of
the board held at varied tilts and distances fix K and dist; views with the
board lying flat on the belt fix the belt plane in the camera frame:

- ``belt_distance_mm`` = the distance from the optical centre to the board's
  plane, n·t (n the board normal, t its origin, both in the camera frame),
  plus the board's thickness (the printed face lies that far above the belt),
  averaged over the on-belt views;
- the angle between the optical axis and the belt normal, which the contract
  assumes to be zero; it is reported, and warned about above
  MAX_AXIS_TILT_DEG.

For one camera, cv2.calibrateCamera already is the joint refinement (one
Levenberg–Marquardt problem over the intrinsics and every view's pose), so it
is used as it is; outlier views are dropped as for the hand cameras
(:mod:`cellctl.calibration.views`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellctl.calibration.detection import BoardDetection
from cellctl.calibration.estimation import calibrate_camera
from cellctl.calibration.geometry import intrinsics_to_K_dist, project, transform_points
from cellctl.calibration.views import DropLog, refine_without_outliers, require_pairs
from cellctl.config.cameras import CamerasConfig

MIN_MODEL_VIEWS = 5
MAX_AXIS_TILT_DEG = 1.0


@dataclass(frozen=True)
class ModelView:
    label: str
    detection: BoardDetection
    on_belt: bool


@dataclass(frozen=True)
class MonoSolution:
    intrinsics: np.ndarray      # (9,)
    T_cam_board: np.ndarray     # (n, 4, 4)
    residuals: np.ndarray       # (N, 2) px, all views stacked


@dataclass(frozen=True)
class ModelCameraResult:
    views: list[ModelView]
    solution: MonoSolution
    view_rms: np.ndarray
    belt_distance_mm: float | None     # None without an on-belt view
    belt_distance_spread_mm: float | None
    axis_tilt_deg: float | None

    @property
    def belt_mm_per_px(self) -> float | None:
        """The photo's scale on the belt at the image centre (belt_distance_mm / fx)."""
        return None if self.belt_distance_mm is None else self.belt_distance_mm / float(self.solution.intrinsics[0])

    @property
    def rms_px(self) -> float:
        return float(np.sqrt(np.mean((self.solution.residuals ** 2).sum(axis=1))))

    def cameras(self, cams: CamerasConfig) -> CamerasConfig:
        """CAMS.yaml with the model camera's K, dist and (when measured) belt_distance_mm new."""
        K, dist = intrinsics_to_K_dist(self.solution.intrinsics)
        data = cams.model_dump()
        data["model"].update(K=K.tolist(), dist=dist.tolist())
        if self.belt_distance_mm is not None:
            data["model"]["belt_distance_mm"] = self.belt_distance_mm
        return CamerasConfig.model_validate(data)


def _solve(detections: list[BoardDetection], image_size, K0, dist0) -> tuple[MonoSolution, np.ndarray]:
    intrinsics, poses, _ = calibrate_camera(detections, image_size, K0, dist0)
    residuals, rms = [], []
    for d, T in zip(detections, poses):
        r = project(intrinsics, transform_points(T, d.object_points)) - d.image_points
        residuals.append(r)
        rms.append(float(np.sqrt(np.mean((r ** 2).sum(axis=1)))))
    return MonoSolution(intrinsics, np.asarray(poses), np.concatenate(residuals)), np.array(rms)


def calibrate_model_camera(views: list[ModelView], cams: CamerasConfig, dropped: DropLog, total: int,
                           board_thickness_mm: float) -> ModelCameraResult:
    """Calibrate from the views in which the board was found; InputError below MIN_MODEL_VIEWS."""
    require_pairs("model", len(views), MIN_MODEL_VIEWS, total, dropped)
    size = tuple(cams.model.image_size)

    def refine(kept: list[int], previous):
        if previous is None:
            K0, dist0 = cams.model.K_array, cams.model.dist_array
        else:
            K0, dist0 = intrinsics_to_K_dist(previous[0].intrinsics)
        solution, rms = _solve([views[i].detection for i in kept], size, K0, dist0)
        return solution, {"model": rms}

    kept, solution, rms = refine_without_outliers("model", views, MIN_MODEL_VIEWS, total, dropped, refine)
    used = [views[i] for i in kept]
    distances, tilts = [], []
    for view, T in zip(used, solution.T_cam_board):
        if not view.on_belt:
            continue
        normal = T[:3, 2] * np.sign(T[2, 2] or 1.0)     # pointing away from the camera, into the belt
        distances.append(float(normal @ T[:3, 3]) + board_thickness_mm)
        tilts.append(float(np.degrees(np.arccos(np.clip(normal[2], -1.0, 1.0)))))
    if distances:
        belt, spread, tilt = float(np.mean(distances)), float(np.std(distances)), float(np.mean(tilts))
    else:
        belt = spread = tilt = None
    return ModelCameraResult(used, solution, rms["model"], belt, spread, tilt)
