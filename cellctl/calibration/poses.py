"""Planning the arm poses of a hand–eye calibration over a board lying on the belt.

The hand–eye transform is fixed only by rotations of the hand about at least
two different axes (Tsai & Lenz 1989), and the more the better: the poses are
rings of tilts (0° and up to ``max_tilt_deg``, about 35°) at spread azimuths
around the board's centre, with turns of the hand about its z axis and two
distances.  A candidate is kept when

- both hand cameras (their nominal K, dist and T_hand_cam) see the whole board,
  ``margin_px`` inside the image and at most 60° off its normal;
- the IK reaches it (Σ_H on the tool "hand" of the arm's kinematics) within the
  joint limits; and
- the configuration keeps every watched point inside the safe volume and out of
  every keep-out box (:class:`cellctl.motion.workspace.Workspace`).

Each IK starts from the previous pose's joints, so neighbouring poses stay in one
branch of the redundant arm.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from cellctl.calibration.board import BoardConfig
from cellctl.calibration.geometry import invert, transform_points
from cellctl.config.cameras import CamerasConfig
from cellctl.errors import SafetyRangeError


def board_outline(board: BoardConfig) -> np.ndarray:
    """(4, 3) outer corners of the chessboard area in Σ_B."""
    w, h = board.squares_x * board.square_mm, board.squares_y * board.square_mm
    return np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], np.float64)


def outline_in_image(K: np.ndarray, dist: np.ndarray, image_size, T_cam_board: np.ndarray, outline: np.ndarray,
                     margin_px: float = 8.0, max_view_angle_deg: float = 60.0) -> bool:
    """True when the board ``outline`` (Σ_B points) lies in front of the camera,
    inside its image by ``margin_px`` and seen at most ``max_view_angle_deg``
    off the board's normal (its markers stay readable)."""
    in_cam = transform_points(T_cam_board, outline)
    if np.any(in_cam[:, 2] <= 50.0):
        return False
    centre = in_cam.mean(axis=0)
    cos_angle = abs(float(T_cam_board[:3, 2] @ centre)) / float(np.linalg.norm(centre))
    if cos_angle < np.cos(np.radians(max_view_angle_deg)):
        return False
    rvec, _ = cv2.Rodrigues(T_cam_board[:3, :3])
    uv = cv2.projectPoints(outline.reshape(-1, 1, 3), rvec, T_cam_board[:3, 3], K, dist)[0].reshape(-1, 2)
    width, height = image_size
    return bool(np.all(uv >= margin_px) and np.all(uv[:, 0] <= width - 1 - margin_px)
                and np.all(uv[:, 1] <= height - 1 - margin_px))


def board_lying_face_up(board: BoardConfig, centre_xyz_mm, yaw_deg: float = 0.0) -> np.ndarray:
    """T_base_board of the board lying face up (z_B down into the belt), its centre at
    ``centre_xyz_mm`` (base frame) and x_B turned ``yaw_deg`` from base x about base z.

    >>> board = BoardConfig(type="charuco", squares_x=7, squares_y=5, square_mm=40.0, marker_mm=30.0,
    ...                     dictionary="DICT_5X5_100")
    >>> T = board_lying_face_up(board, (-700.0, 0.0, -180.0))
    >>> transform_points(T, [[140.0, 100.0, 0.0]]).round(6).tolist(), T[:3, 2].tolist()
    ([[-700.0, 0.0, -180.0]], [0.0, 0.0, -1.0])
    """
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
    half = 0.5 * board.square_mm * np.array([board.squares_x, board.squares_y, 0.0])
    T[:3, 3] = np.asarray(centre_xyz_mm, np.float64) - T[:3, :3] @ half
    return T


def spread_evenly(items: list, count: int) -> list:
    """``count`` of ``items`` spread evenly over the list, the first and the last included
    (all of them when there are no more than ``count``).

    >>> spread_evenly(list(range(10)), 4)
    [0, 3, 6, 9]
    """
    if count >= len(items):
        return list(items)
    if count <= 1:
        return list(items[:count])
    return [items[int(round(i * (len(items) - 1) / (count - 1)))] for i in range(count)]


@dataclass(frozen=True)
class PlannedPose:
    T_base_hand: np.ndarray
    T_base_flange: np.ndarray
    joints_rad: np.ndarray
    tilt_deg: float
    turn_deg: float


def _axis_angle(axis, angle_deg: float) -> np.ndarray:
    return cv2.Rodrigues(np.radians(angle_deg) * np.asarray(axis, np.float64).reshape(3, 1))[0]


def candidate_hand_poses(board: BoardConfig, T_base_board: np.ndarray, *, max_tilt_deg: float = 35.0,
                         distances_mm: tuple[float, float] = (620.0, 720.0), rings: tuple[int, ...] = (1, 5, 6, 7),
                         max_turn_deg: float = 40.0, aims_mm: tuple[tuple[float, float], ...] = ((0.0, 0.0),)
                         ) -> list[tuple[np.ndarray, float, float]]:
    """(T_base_hand, tilt °, turn °) candidates: ring k of ``rings[k]`` poses at tilt
    k/(len−1)·max_tilt_deg, azimuths spread (and offset ring to ring), turns and
    distances alternating.  Untilted, Σ_H looks along the board's z with x_H along its x.

    The hand aims at the board's centre moved by each of ``aims_mm`` (in Σ_B's x and y):
    aims off the centre put the board off the middle of the images, which separates the
    principal points from the rig's rotation (one ring set per aim, in that order)."""
    centre_B = np.array([0.5 * board.squares_x * board.square_mm, 0.5 * board.squares_y * board.square_mm, 0.0])
    R_facing = T_base_board[:3, :3]
    turns = (0.0, max_turn_deg, -max_turn_deg, 0.5 * max_turn_deg, -0.5 * max_turn_deg)
    candidates = []
    n = 0
    for ring, count, centre in ((r, c, transform_points(T_base_board, [centre_B + [*aim, 0.0]])[0])
                                for aim in aims_mm for r, c in enumerate(rings)):
        tilt = max_tilt_deg * ring / max(len(rings) - 1, 1)
        for k in range(count):
            azimuth = 2 * np.pi * (k / count + 0.5 * ring / count)
            turn = turns[n % len(turns)]
            distance = distances_mm[n % len(distances_mm)]
            R = (R_facing @ _axis_angle([np.cos(azimuth), np.sin(azimuth), 0.0], tilt)
                 @ _axis_angle([0, 0, 1], turn))
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = centre - R @ [0.0, 0.0, distance]
            candidates.append((T, tilt, turn))
            n += 1
    return candidates


def plan_hand_eye_poses(kin, workspace, cams: CamerasConfig, board: BoardConfig, T_base_board: np.ndarray,
                        near_rad: np.ndarray, **candidate_options) -> tuple[list[PlannedPose], list[str]]:
    """The reachable, safe poses that see the board, and why each other candidate was left out."""
    outline = board_outline(board)
    T_hand_flange = invert(kin.tool_matrix("hand"))
    planned: list[PlannedPose] = []
    left_out: list[str] = []
    q = np.asarray(near_rad, np.float64)
    for i, (T_base_hand, tilt, turn) in enumerate(candidate_hand_poses(board, T_base_board, **candidate_options)):
        name = f"pose {i + 1} (tilt {tilt:.0f} deg, turn {turn:+.0f} deg)"
        unseen = [side for side, cam in (("left", cams.left), ("right", cams.right))
                  if not outline_in_image(cam.K_array, cam.dist_array, cam.image_size,
                                          invert(T_base_hand @ cam.T_hand_cam_array) @ T_base_board, outline)]
        if unseen:
            left_out.append(f"{name}: the board is not wholly in the {' and '.join(unseen)} image")
            continue
        result = kin.ik(T_base_hand, q, tool="hand")
        if not result.ok:
            left_out.append(f"{name}: not reachable ({result.reason})")
            continue
        try:
            workspace.check_joints(result.joints_rad)
        except SafetyRangeError as err:
            left_out.append(f"{name}: {err}")
            continue
        q = result.joints_rad
        planned.append(PlannedPose(T_base_hand, T_base_hand @ T_hand_flange, q.copy(), tilt, turn))
    return planned, left_out
