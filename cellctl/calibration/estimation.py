"""Initial guesses with OpenCV's separate functions, for the joint refinement.

cv2.calibrateCamera per camera (starting from the rough K and dist of
CAMS.yaml), the rig as the mean of the per-view relative poses, board poses by
cv2.solvePnP, and the hand–eye transform by cv2.calibrateHandEye.  These are
good enough to start from, not the answer (see refinement).
"""

from __future__ import annotations

import cv2
import numpy as np

from cellctl.calibration.detection import BoardDetection
from cellctl.calibration.geometry import K_dist_to_intrinsics, intrinsics_to_K_dist, invert, mean_pose
from cellctl.errors import InputError


def rvec_tvec_to_matrix(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.asarray(rvec, np.float64).reshape(3, 1))[0]
    T[:3, 3] = np.asarray(tvec, np.float64).ravel()
    return T


def calibrate_camera(detections: list[BoardDetection], image_size: tuple[int, int], K0: np.ndarray,
                     dist0: np.ndarray, flags: int = cv2.CALIB_USE_INTRINSIC_GUESS
                     ) -> tuple[np.ndarray, list[np.ndarray], float]:
    """cv2.calibrateCamera: intrinsics (9,), the board pose T_cam_board per view, RMS px."""
    objects = [d.object_points.astype(np.float32) for d in detections]
    images = [d.image_points.astype(np.float32) for d in detections]
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
    try:
        rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(objects, images, tuple(image_size), K0.copy(),
                                                         dist0.reshape(1, 5).copy(), flags=flags, criteria=criteria)
    except cv2.error as err:
        raise InputError(f"OpenCV could not calibrate from these views ({str(err).strip().splitlines()[-1][:120]})") from err
    return K_dist_to_intrinsics(K, dist), [rvec_tvec_to_matrix(r, t) for r, t in zip(rvecs, tvecs)], float(rms)


def board_pose(detection: BoardDetection, intrinsics: np.ndarray) -> np.ndarray:
    """T_cam_board of one view by cv2.solvePnP (IPPE for the plane, then Levenberg–Marquardt)."""
    K, dist = intrinsics_to_K_dist(intrinsics)
    ok, rvec, tvec = cv2.solvePnP(detection.object_points, detection.image_points, K, dist,
                                  flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        ok, rvec, tvec = cv2.solvePnP(detection.object_points, detection.image_points, K, dist,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
    rvec, tvec = cv2.solvePnPRefineLM(detection.object_points, detection.image_points, K, dist, rvec, tvec)
    return rvec_tvec_to_matrix(rvec, tvec)


def initial_rig(T_L_board: list[np.ndarray], T_R_board: list[np.ndarray]) -> np.ndarray:
    """T_R_L as the mean of the per-view T_R_board · T_L_board⁻¹."""
    return mean_pose([TR @ invert(TL) for TL, TR in zip(T_L_board, T_R_board)])


def hand_eye_opencv(T_base_hand: list[np.ndarray], T_cam_board: list[np.ndarray],
                    method: int = cv2.CALIB_HAND_EYE_PARK) -> np.ndarray:
    """T_hand_cam by cv2.calibrateHandEye (AX = XB over the pairs' motions)."""
    try:
        R, t = cv2.calibrateHandEye([T[:3, :3] for T in T_base_hand], [T[:3, 3] for T in T_base_hand],
                                    [T[:3, :3] for T in T_cam_board], [T[:3, 3] for T in T_cam_board],
                                    method=method)
    except cv2.error as err:
        raise InputError(f"OpenCV's hand-eye solver failed ({str(err).strip().splitlines()[-1][:120]})") from err
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, np.asarray(t).ravel()
    if not np.all(np.isfinite(T)):
        raise InputError("the hand motions do not fix the hand-eye transform: rotate the hand about "
                         "at least two different axes between pairs")
    return T
