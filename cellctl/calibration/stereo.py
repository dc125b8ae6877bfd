"""Calibrating the hand's stereo pair: both cameras' intrinsics and their relative pose.

1. cv2.calibrateCamera per camera, from CAMS.yaml's rough K and dist;
2. the rig T_R_L as the mean of the views' relative poses;
3. the joint refinement of :func:`cellctl.calibration.refinement.refine_stereo`,
   dropping outlier views (:mod:`cellctl.calibration.views`) and refining again.

The board and the hand may both move between pairs: every view has its own board pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellctl.calibration.estimation import calibrate_camera, initial_rig
from cellctl.calibration.geometry import intrinsics_to_K_dist, invert, rotation_angle_deg
from cellctl.calibration.refinement import Observations, StereoSolution, refine_stereo
from cellctl.calibration.views import (
    DropLog,
    PairDetections,
    ReprojectionRMS,
    refine_without_outliers,
    require_pairs,
)
from cellctl.config.cameras import CamerasConfig

MIN_STEREO_PAIRS = 5


@dataclass(frozen=True)
class StereoResult(ReprojectionRMS):
    pairs: list[PairDetections]   # the pairs used
    solution: StereoSolution
    left_view_rms: np.ndarray     # (n,) px per used pair
    right_view_rms: np.ndarray
    rig_rotation_spread_deg: float   # RMS of the per-view relative poses about the solution
    rig_translation_spread_mm: float

    @property
    def T_L_R(self) -> np.ndarray:
        """The right camera's pose in the left camera's frame."""
        return invert(self.solution.T_R_L)

    @property
    def baseline_mm(self) -> float:
        return float(np.linalg.norm(self.solution.T_R_L[:3, 3]))


    def cameras(self, cams: CamerasConfig) -> CamerasConfig:
        """CAMS.yaml with new intrinsics and the right camera placed by the rig
        (left T_hand_cam kept): T_hand_R = T_hand_L · T_L_R."""
        K_left, dist_left = intrinsics_to_K_dist(self.solution.intrinsics_left)
        K_right, dist_right = intrinsics_to_K_dist(self.solution.intrinsics_right)
        T_hand_R = cams.left.T_hand_cam_array @ self.T_L_R
        data = cams.model_dump()
        data["left"].update(K=K_left.tolist(), dist=dist_left.tolist())
        data["right"].update(K=K_right.tolist(), dist=dist_right.tolist(), T_hand_cam=T_hand_R.tolist())
        return CamerasConfig.model_validate(data)


def _relative_pose_spread(T_R_L: np.ndarray, per_view: list[np.ndarray]) -> tuple[float, float]:
    rotations = [rotation_angle_deg(T_R_L[:3, :3].T @ T[:3, :3]) for T in per_view]
    translations = [float(np.linalg.norm(T[:3, 3] - T_R_L[:3, 3])) for T in per_view]
    return float(np.sqrt(np.mean(np.square(rotations)))), float(np.sqrt(np.mean(np.square(translations))))


def calibrate_stereo(pairs: list[PairDetections], cams: CamerasConfig, dropped: DropLog,
                     total: int) -> StereoResult:
    """Calibrate from the pairs in which the board was found in both images;
    outliers are added to ``dropped``.  InputError when fewer than
    MIN_STEREO_PAIRS remain."""
    require_pairs("stereo", len(pairs), MIN_STEREO_PAIRS, total, dropped)
    sizes = (tuple(cams.left.image_size), tuple(cams.right.image_size))
    intr_left, T_L_board, _ = calibrate_camera([p.left for p in pairs], sizes[0], cams.left.K_array,
                                               cams.left.dist_array)
    intr_right, T_R_board, _ = calibrate_camera([p.right for p in pairs], sizes[1], cams.right.K_array,
                                                cams.right.dist_array)
    T_R_L = initial_rig(T_L_board, T_R_board)
    per_view_rig = [TR @ invert(TL) for TL, TR in zip(T_L_board, T_R_board)]

    def refine(kept: list[int], previous):
        if previous is None:
            start = (intr_left, intr_right, T_R_L, np.asarray(T_L_board)[kept])
        else:
            last, positions = previous
            start = (last.intrinsics_left, last.intrinsics_right, last.T_R_L, last.T_L_board[positions])
        left = Observations.stack([pairs[i].left for i in kept])
        right = Observations.stack([pairs[i].right for i in kept])
        solution = refine_stereo(left, right, *start)
        return solution, {"left": left.view_rms(solution.residuals_left, len(kept)),
                          "right": right.view_rms(solution.residuals_right, len(kept))}

    kept, solution, rms = refine_without_outliers("stereo", pairs, MIN_STEREO_PAIRS, total,
                                                                  dropped, refine)
    left_rms, right_rms = rms["left"], rms["right"]
    used = [pairs[i] for i in kept]
    per_view_rig = [per_view_rig[i] for i in kept]
    rot_spread, trans_spread = _relative_pose_spread(solution.T_R_L, per_view_rig)
    return StereoResult(used, solution, left_rms, right_rms, rot_spread, trans_spread)
