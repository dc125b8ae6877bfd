"""Rigid transforms and OpenCV's camera model, vectorised for the refinement.

Poses are 4×4 homogeneous matrices in millimetres; a pose parameter vector is
(rx, ry, rz, tx, ty, tz): a rotation vector (Rodrigues) and a translation.
Intrinsics are (fx, fy, cx, cy, k1, k2, p1, p2, k3), OpenCV's pinhole model
with its 5-coefficient distortion.

>>> import cv2, numpy as np
>>> rng = np.random.default_rng(0)
>>> points = rng.uniform(-100, 100, (20, 3)) + [0, 0, 600]
>>> intrinsics = np.array([820.0, 818.0, 321.0, 239.0, -0.08, 0.03, 5e-4, -3e-4, 0.01])
>>> ours = project(intrinsics, points)
>>> K, dist = intrinsics_to_K_dist(intrinsics)
>>> theirs = cv2.projectPoints(points, np.zeros(3), np.zeros(3), K, dist)[0].reshape(-1, 2)
>>> bool(np.abs(ours - theirs).max() < 1e-9)
True
>>> T = pose_to_matrix(np.array([0.1, -0.2, 0.3, 10.0, 20.0, 30.0]))
>>> np.allclose(matrix_to_pose(T), [0.1, -0.2, 0.3, 10.0, 20.0, 30.0])
True
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

INTRINSIC_NAMES = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def pose_to_matrix(pose: np.ndarray) -> np.ndarray:
    """(6,) → 4×4, or (n, 6) → (n, 4, 4)."""
    pose = np.asarray(pose, np.float64)
    flat = pose.reshape(-1, 6)
    T = np.tile(np.eye(4), (len(flat), 1, 1))
    T[:, :3, :3] = Rotation.from_rotvec(flat[:, :3]).as_matrix()
    T[:, :3, 3] = flat[:, 3:]
    return T[0] if pose.ndim == 1 else T


def matrix_to_pose(T: np.ndarray) -> np.ndarray:
    """4×4 → (6,) (the inverse of :func:`pose_to_matrix`)."""
    T = np.asarray(T, np.float64)
    return np.concatenate([Rotation.from_matrix(T[:3, :3]).as_rotvec(), T[:3, 3]])


def invert(T: np.ndarray) -> np.ndarray:
    """The inverse of a rigid 4×4 transform."""
    R, t = T[:3, :3], T[:3, 3]
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R.T, -R.T @ t
    return out


def orthonormalised(T: np.ndarray) -> np.ndarray:
    """``T`` with its rotation replaced by the nearest rotation (SVD), for
    matrices read from files with a few digits."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    out = np.array(T, np.float64)
    out[:3, :3] = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return out


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle of a rotation matrix, degrees."""
    return float(np.degrees(np.linalg.norm(Rotation.from_matrix(R).as_rotvec())))


def mean_pose(poses: list[np.ndarray]) -> np.ndarray:
    """The chordal mean of rotations (projected onto SO(3)) and the mean translation."""
    stack = np.asarray(poses, np.float64)
    T = np.eye(4)
    T[:3, :3] = stack[:, :3, :3].mean(axis=0)
    T[:3, 3] = stack[:, :3, 3].mean(axis=0)
    return orthonormalised(T)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return np.asarray(points, np.float64) @ T[:3, :3].T + T[:3, 3]


def intrinsics_to_K_dist(intrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    fx, fy, cx, cy = intrinsics[:4]
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), np.array(intrinsics[4:9], np.float64)


def K_dist_to_intrinsics(K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *np.asarray(dist, np.float64).ravel()[:5]])


def project(intrinsics: np.ndarray, points_cam: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points → (N, 2) pixels, OpenCV's model written out
    (cv2.projectPoints takes one pose per call; the refinement projects every
    view at once)."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = intrinsics
    z = points_cam[:, 2]
    x, y = points_cam[:, 0] / z, points_cam[:, 1] / z
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([fx * xd + cx, fy * yd + cy], axis=1)


def perturbed(T0: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """T0 · exp(delta): poses (n, 4, 4) moved by small pose vectors (n, 6).

    The refinements solve for such deltas rather than for rotation vectors of
    the poses themselves, which are singular at 180° (a board turned over).
    """
    return np.einsum("nij,njk->nik", T0, pose_to_matrix(np.asarray(delta).reshape(-1, 6)))


def transform_per_view(T: np.ndarray, view_index: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Point k through the pose ``T[view_index[k]]`` of its view ((n, 4, 4) poses)."""
    return np.einsum("kij,kj->ki", T[view_index, :3, :3], points) + T[view_index, :3, 3]
