"""Calibrating the stereo pair's pose on the hand (T_hand_cam of both cameras).

The board is fixed in the world and the arm moves between pairs;
T_base_hand = T_base_flange · T_flange_hand is known at each pair from the
arm's forward kinematics.  The intrinsics and the rig (T_L_R) are taken from
CAMS.yaml and held: the pair moves as one rigid body.

1. the board pose in the left camera of every pair by cv2.solvePnP;
2. T_hand_L by cv2.calibrateHandEye (Park–Martin), T_base_board as the mean of
   T_base_hand · T_hand_L · T_L_board over the pairs;
3. the joint refinement of :func:`cellctl.calibration.refinement.refine_hand_eye`
   on the corners of both cameras, dropping outlier pairs and refining again.

The residual board pose spread is how far each pair's own estimate of the
board's world pose, T_base_hand · T_hand_L · T_L_board (T_L_board fitted to
that pair's corners in both images), lies from the joint T_base_board: the RMS
of the rotation angle between them, and the RMS distance of the board's centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cellctl.calibration.estimation import board_pose, hand_eye_opencv
from cellctl.calibration.geometry import K_dist_to_intrinsics, invert, mean_pose, rotation_angle_deg, transform_points
from cellctl.calibration.report import hand_motion_warnings
from cellctl.calibration.refinement import HandEyeSolution, Observations, refine_board_pose, refine_hand_eye
from cellctl.calibration.views import (
    DropLog,
    PairDetections,
    ReprojectionRMS,
    refine_without_outliers,
    require_pairs,
)
from cellctl.config.cameras import CamerasConfig
from cellctl.errors import InputError

MIN_HAND_EYE_PAIRS = 4
# Below this RMS rotation about the hand's second motion axis, T_hand_L is not fixed by the data
# (AX = XB with rotations about one axis leaves a translation along it free).
MIN_SECOND_AXIS_REFUSE_DEG = 1.0


@dataclass(frozen=True)
class HandEyeResult(ReprojectionRMS):
    pairs: list[PairDetections]
    solution: HandEyeSolution
    T_base_hand: np.ndarray        # (n, 4, 4) of the pairs used
    T_L_board: np.ndarray          # (n, 4, 4) per-pair board pose in the left camera
    left_view_rms: np.ndarray
    right_view_rms: np.ndarray
    rotation_residual_deg: float
    translation_residual_mm: float
    T_L_R: np.ndarray


    def cameras(self, cams: CamerasConfig) -> CamerasConfig:
        """CAMS.yaml with T_hand_L new and T_hand_R = T_hand_L · T_L_R (the rig kept)."""
        data = cams.model_dump()
        data["left"]["T_hand_cam"] = self.solution.T_hand_L.tolist()
        data["right"]["T_hand_cam"] = (self.solution.T_hand_L @ self.T_L_R).tolist()
        return CamerasConfig.model_validate(data)


def board_pose_spread(T_base_board: np.ndarray, per_pair: list[np.ndarray], centre_B: np.ndarray
                      ) -> tuple[float, float]:
    """(RMS rotation angle °, RMS board-centre distance mm) of ``per_pair`` about ``T_base_board``."""
    angles = [rotation_angle_deg(T_base_board[:3, :3].T @ T[:3, :3]) for T in per_pair]
    centre = transform_points(T_base_board, centre_B[None])[0]
    distances = [float(np.linalg.norm(transform_points(T, centre_B[None])[0] - centre)) for T in per_pair]
    return float(np.sqrt(np.mean(np.square(angles)))), float(np.sqrt(np.mean(np.square(distances))))


def calibrate_hand_eye(pairs: list[PairDetections], cams: CamerasConfig, T_flange_hand: np.ndarray,
                       dropped: DropLog, total: int, centre_B: np.ndarray) -> HandEyeResult:
    """Calibrate from pairs that carry ``T_base_flange``; ``centre_B`` is the board's centre in Σ_B."""
    require_pairs("hand-eye", len(pairs), MIN_HAND_EYE_PAIRS, total, dropped)
    motion, _ = hand_motion_warnings(np.array([p.T_base_flange @ T_flange_hand for p in pairs]))
    if motion["second_axis_rms_deg"] < MIN_SECOND_AXIS_REFUSE_DEG:
        raise InputError(f"calibrate hand-eye: the hand turned {motion['max_rotation_deg']:.1f} deg at most and "
                         f"{motion['second_axis_rms_deg']:.1f} deg (RMS) about a second axis between the pairs; "
                         f"the hand-eye transform needs turns about two different axes")
    intr_left = K_dist_to_intrinsics(cams.left.K_array, cams.left.dist_array)
    intr_right = K_dist_to_intrinsics(cams.right.K_array, cams.right.dist_array)
    T_L_R = invert(cams.left.T_hand_cam_array) @ cams.right.T_hand_cam_array
    T_R_L = invert(T_L_R)
    T_base_hand = [p.T_base_flange @ T_flange_hand for p in pairs]
    T_L_board = [refine_board_pose(p.left, p.right, intr_left, intr_right, T_R_L, board_pose(p.left, intr_left))
                 for p in pairs]
    T_hand_L = hand_eye_opencv(T_base_hand, T_L_board)
    T_base_board = mean_pose([H @ T_hand_L @ B for H, B in zip(T_base_hand, T_L_board)])

    def refine(kept: list[int], previous):
        start = (T_hand_L, T_base_board) if previous is None else (previous[0].T_hand_L, previous[0].T_base_board)
        left = Observations.stack([pairs[i].left for i in kept])
        right = Observations.stack([pairs[i].right for i in kept])
        solution = refine_hand_eye(left, right, intr_left, intr_right, T_R_L,
                                   np.asarray(T_base_hand)[kept], *start)
        return solution, {"left": left.view_rms(solution.residuals_left, len(kept)),
                          "right": right.view_rms(solution.residuals_right, len(kept))}

    kept, solution, rms = refine_without_outliers("hand-eye", pairs, MIN_HAND_EYE_PAIRS, total,
                                                                  dropped, refine)
    left_rms, right_rms = rms["left"], rms["right"]
    used = [pairs[i] for i in kept]
    T_base_hand = [T_base_hand[i] for i in kept]
    T_L_board = [T_L_board[i] for i in kept]
    per_pair = [H @ solution.T_hand_L @ B for H, B in zip(T_base_hand, T_L_board)]
    rotation, translation = board_pose_spread(solution.T_base_board, per_pair, centre_B)
    return HandEyeResult(used, solution, np.asarray(T_base_hand), np.asarray(T_L_board), left_rms, right_rms,
                         rotation, translation, T_L_R)


def refine_jointly(result: HandEyeResult, cams: CamerasConfig) -> tuple[CamerasConfig, float]:
    """The final joint refinement of a hand–eye result (:func:`refine_all`: both cameras'
    intrinsics, the rig, T_hand_L and T_base_board over every corner of its pairs), from
    ``cams`` (the intrinsics and rig the hand–eye step held) and the result; returns the
    cameras file with all of them new and the reprojection RMS (px)."""
    from cellctl.calibration.geometry import intrinsics_to_K_dist
    from cellctl.calibration.refinement import refine_all

    left = Observations.stack([p.left for p in result.pairs])
    right = Observations.stack([p.right for p in result.pairs])
    solution = refine_all(left, right, K_dist_to_intrinsics(cams.left.K_array, cams.left.dist_array),
                          K_dist_to_intrinsics(cams.right.K_array, cams.right.dist_array), invert(result.T_L_R),
                          result.T_base_hand, result.solution.T_hand_L, result.solution.T_base_board)
    data = cams.model_dump()
    for side, intrinsics in (("left", solution.intrinsics_left), ("right", solution.intrinsics_right)):
        K, dist = intrinsics_to_K_dist(intrinsics)
        data[side].update(K=K.tolist(), dist=np.asarray(dist).ravel().tolist())
    data["left"]["T_hand_cam"] = solution.T_hand_L.tolist()
    data["right"]["T_hand_cam"] = (solution.T_hand_L @ invert(solution.T_R_L)).tolist()
    both = np.concatenate([solution.residuals_left, solution.residuals_right])
    return CamerasConfig.model_validate(data), float(np.sqrt(np.mean((both ** 2).sum(axis=1))))
