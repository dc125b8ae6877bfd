"""The joint refinements: one least-squares problem over everything the images constrain.

Both problems minimise the reprojection error of every detected corner in both
images, in pixels, with scipy.optimize.least_squares (trust-region reflective,
finite differences over a sparse Jacobian pattern: a corner depends on its
camera's intrinsics, its view's pose and, for the right camera, the rig):

- **stereo**: the intrinsics of both cameras, the rig (T_R_L, left-camera
  coordinates to right-camera coordinates) and the board pose T_L_B of every
  view (each pose as a small motion T0 · exp(δ) from its initial guess).  OpenCV's stereoCalibrate fixes or separately pre-estimates parts of
  this; here every parameter sees every observation.
- **hand–eye**: T_hand_L (the left camera in Σ_H) and T_base_board, with the
  intrinsics and the rig held as given; every pair's corners are predicted by
  p_L = (T_base_hand · T_hand_L)⁻¹ · T_base_board · p_B and p_R = T_R_L · p_L.
  AX = XB solvers (cv2.calibrateHandEye) instead fit per-pair board poses that
  already carry the PnP error, one camera at a time.

The standard deviations come from the Gauss–Newton covariance
(JᵀJ)⁻¹ · σ², σ² = 2·cost / (m − n), at the solution.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix

from cellctl.calibration.detection import BoardDetection
from cellctl.calibration.geometry import (
    invert,
    perturbed,
    project,
    transform_per_view,
    transform_points,
)

_TOLERANCES = {"ftol": 1e-12, "xtol": 1e-12, "gtol": 1e-12}


@dataclass(frozen=True)
class Observations:
    """The corners of all views of one camera, stacked: ``view[k]`` is the view of corner k."""

    view: np.ndarray        # (N,) int
    object_points: np.ndarray  # (N, 3)
    image_points: np.ndarray   # (N, 2)

    @classmethod
    def stack(cls, detections: list[BoardDetection]) -> "Observations":
        return cls(
            np.concatenate([np.full(len(d), i) for i, d in enumerate(detections)]).astype(int),
            np.concatenate([d.object_points for d in detections]),
            np.concatenate([d.image_points for d in detections]),
        )

    def view_rms(self, residuals: np.ndarray, n_views: int) -> np.ndarray:
        """RMS (px) of the 2-D residuals (N, 2) per view."""
        sq = np.bincount(self.view, weights=(residuals ** 2).sum(axis=1), minlength=n_views)
        count = np.bincount(self.view, minlength=n_views)
        return np.sqrt(sq / np.maximum(count, 1))


def _standard_deviations(result) -> np.ndarray:
    J = result.jac.toarray() if hasattr(result.jac, "toarray") else np.asarray(result.jac)
    m, n = J.shape
    sigma2 = 2.0 * result.cost / max(m - n, 1)
    try:
        cov = np.linalg.inv(J.T @ J) * sigma2
    except np.linalg.LinAlgError:
        return np.full(n, np.nan)
    return np.sqrt(np.clip(np.diag(cov), 0.0, None))


@dataclass(frozen=True)
class StereoSolution:
    intrinsics_left: np.ndarray   # (9,)
    intrinsics_right: np.ndarray  # (9,)
    T_R_L: np.ndarray             # 4×4: left-camera coordinates → right-camera coordinates
    T_L_board: np.ndarray         # (n, 4, 4) board pose of each view in the left camera
    residuals_left: np.ndarray    # (N_L, 2) px
    residuals_right: np.ndarray   # (N_R, 2) px
    std_left: np.ndarray          # (9,) standard deviations of the intrinsics
    std_right: np.ndarray
    std_rig: np.ndarray           # (6,) of δ: rotation (rad) and translation (mm)


def refine_stereo(left: Observations, right: Observations, intrinsics_left: np.ndarray,
                  intrinsics_right: np.ndarray, T_R_L: np.ndarray, T_L_board: np.ndarray) -> StereoSolution:
    """Refine intrinsics, rig and view poses from the initial guesses given."""
    n_views = len(T_L_board)
    T0 = np.concatenate([T_R_L[None], np.asarray(T_L_board)])
    x0 = np.concatenate([intrinsics_left, intrinsics_right, np.zeros(6 * (n_views + 1))])

    def residuals(x: np.ndarray) -> np.ndarray:
        T = perturbed(T0, x[18:])
        r_left = project(x[0:9], transform_per_view(T[1:], left.view, left.object_points)) - left.image_points
        in_right = transform_points(T[0], transform_per_view(T[1:], right.view, right.object_points))
        r_right = project(x[9:18], in_right) - right.image_points
        return np.concatenate([r_left.ravel(), r_right.ravel()])

    n_left = 2 * len(left.view)
    sparsity = lil_matrix((n_left + 2 * len(right.view), x0.size), dtype=np.int8)
    for rows, obs, fixed in ((np.arange(n_left), left, range(0, 9)),
                             (n_left + np.arange(2 * len(right.view)), right, range(9, 24))):
        view_of_row = np.repeat(obs.view, 2)
        for column in fixed:
            sparsity[rows, column] = 1
        for j in range(6):
            sparsity[rows, 24 + 6 * view_of_row + j] = 1
    result = least_squares(residuals, x0, jac_sparsity=sparsity, x_scale="jac", method="trf", **_TOLERANCES,
                           max_nfev=200)
    x = result.x
    r = residuals(x)
    std = _standard_deviations(result)
    T = perturbed(T0, x[18:])
    return StereoSolution(
        x[0:9].copy(), x[9:18].copy(), T[0], T[1:],
        r[:n_left].reshape(-1, 2), r[n_left:].reshape(-1, 2), std[0:9], std[9:18], std[18:24],
    )


@dataclass(frozen=True)
class HandEyeSolution:
    T_hand_L: np.ndarray          # 4×4 left camera in Σ_H
    T_base_board: np.ndarray      # 4×4
    residuals_left: np.ndarray    # (N_L, 2) px
    residuals_right: np.ndarray
    std_hand_L: np.ndarray        # (6,) rotation vector (rad), translation (mm)
    std_base_board: np.ndarray


def refine_hand_eye(left: Observations, right: Observations, intrinsics_left: np.ndarray,
                    intrinsics_right: np.ndarray, T_R_L: np.ndarray, T_base_hand: np.ndarray,
                    T_hand_L: np.ndarray, T_base_board: np.ndarray) -> HandEyeSolution:
    """Refine T_hand_L and T_base_board; ``T_base_hand`` (n, 4, 4) are the known hand poses."""
    T_hand_base = np.array([invert(T) for T in T_base_hand])
    T0 = np.array([T_hand_L, T_base_board], np.float64)

    def board_in_left(T: np.ndarray, obs: Observations) -> np.ndarray:
        # p_L = T_L_hand · T_hand_base(view) · T_base_board · p_B
        in_base = transform_points(T[1], obs.object_points)
        return transform_points(invert(T[0]), transform_per_view(T_hand_base, obs.view, in_base))

    def residuals(x: np.ndarray) -> np.ndarray:
        T = perturbed(T0, x)
        r_left = project(intrinsics_left, board_in_left(T, left)) - left.image_points
        r_right = project(intrinsics_right, transform_points(T_R_L, board_in_left(T, right))) - right.image_points
        return np.concatenate([r_left.ravel(), r_right.ravel()])

    result = least_squares(residuals, np.zeros(12), x_scale="jac", method="trf", **_TOLERANCES, max_nfev=200)
    r = residuals(result.x)
    n_left = 2 * len(left.view)
    std = _standard_deviations(result)
    T = perturbed(T0, result.x)
    return HandEyeSolution(T[0], T[1], r[:n_left].reshape(-1, 2), r[n_left:].reshape(-1, 2), std[0:6], std[6:12])


def refine_board_pose(left, right, intrinsics_left: np.ndarray, intrinsics_right: np.ndarray,
                      T_R_L: np.ndarray, T_L_board: np.ndarray) -> np.ndarray:
    """T_L_board of one pair from the corners of both images (intrinsics and rig held),
    starting from ``T_L_board``; ``left`` and ``right`` are BoardDetections."""
    T0 = np.asarray(T_L_board, np.float64)[None]

    def residuals(x: np.ndarray) -> np.ndarray:
        T = perturbed(T0, x)[0]
        in_left = transform_points(T, left.object_points)
        in_right = transform_points(T_R_L @ T, right.object_points)
        return np.concatenate([(project(intrinsics_left, in_left) - left.image_points).ravel(),
                               (project(intrinsics_right, in_right) - right.image_points).ravel()])

    result = least_squares(residuals, np.zeros(6), x_scale="jac", method="trf", **_TOLERANCES, max_nfev=100)
    return perturbed(T0, result.x)[0]


@dataclass(frozen=True)
class JointSolution:
    intrinsics_left: np.ndarray   # (9,)
    intrinsics_right: np.ndarray  # (9,)
    T_R_L: np.ndarray             # 4×4 left-camera coordinates → right-camera coordinates
    T_hand_L: np.ndarray          # 4×4 left camera in Σ_H
    T_base_board: np.ndarray      # 4×4
    residuals_left: np.ndarray    # (N_L, 2) px
    residuals_right: np.ndarray
    std: np.ndarray               # (36,): intrinsics left, right, then δ of rig, hand, board


def refine_all(left: Observations, right: Observations, intrinsics_left: np.ndarray,
               intrinsics_right: np.ndarray, T_R_L: np.ndarray, T_base_hand: np.ndarray,
               T_hand_L: np.ndarray, T_base_board: np.ndarray) -> JointSolution:
    """Everything a fixed board seen from a moving hand constrains, in one problem: both
    cameras' intrinsics, the rig, T_hand_L and T_base_board, every view placed by its known
    hand pose (``T_base_hand``, (n, 4, 4)): p_L = (T_base_hand · T_hand_L)⁻¹ · T_base_board · p_B,
    p_R = T_R_L · p_L.  Unlike the stereo refinement no view has a pose of its own, so the
    arm's poses constrain the intrinsics too."""
    T_hand_base = np.array([invert(T) for T in T_base_hand])
    T0 = np.array([T_R_L, T_hand_L, T_base_board], np.float64)
    x0 = np.concatenate([intrinsics_left, intrinsics_right, np.zeros(18)])

    def board_in_left(T: np.ndarray, obs: Observations) -> np.ndarray:
        in_base = transform_points(T[2], obs.object_points)
        return transform_points(invert(T[1]), transform_per_view(T_hand_base, obs.view, in_base))

    def residuals(x: np.ndarray) -> np.ndarray:
        T = perturbed(T0, x[18:])
        r_left = project(x[0:9], board_in_left(T, left)) - left.image_points
        r_right = project(x[9:18], transform_points(T[0], board_in_left(T, right))) - right.image_points
        return np.concatenate([r_left.ravel(), r_right.ravel()])

    n_left = 2 * len(left.view)
    sparsity = np.ones((n_left + 2 * len(right.view), x0.size), dtype=np.int8)
    sparsity[:n_left, 9:18] = 0       # the left corners do not depend on the right intrinsics
    sparsity[:n_left, 18:24] = 0      # nor on the rig
    sparsity[n_left:, 0:9] = 0
    result = least_squares(residuals, x0, jac_sparsity=sparsity, x_scale="jac", method="trf", **_TOLERANCES,
                           max_nfev=200)
    r = residuals(result.x)
    T = perturbed(T0, result.x[18:])
    return JointSolution(result.x[0:9].copy(), result.x[9:18].copy(), T[0], T[1], T[2],
                         r[:n_left].reshape(-1, 2), r[n_left:].reshape(-1, 2), _standard_deviations(result))
