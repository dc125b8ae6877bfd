"""Rendered images of a ChArUco calibration board, with known truth.

The board is the one ``cv2.aruco.CharucoBoard.generateImage`` draws, on a
white margin, printed flat.  Rendering works backwards, as in
:mod:`sim_backends.scene.renderer`: every output pixel, sampled ``supersample``²
times, is undistorted (OpenCV's 5-coefficient model, cv2.undistortPoints with
an iteration criterion) into a ray of the camera, the ray hits the board plane,
and cv2.remap samples the board texture there.  The samples are averaged back to
pixels (cv2.INTER_AREA), so the image is the lens model applied exactly, not an
approximation of it.  The texture is low-passed to the sampling rate first
(a symmetric blur keeps the saddle of a chessboard corner where it is).

Board frame Σ_B: OpenCV's object points of the board (origin at the outer corner
of the first square, x along squares_x, y along squares_y, z = x × y, mm).

>>> import cv2, numpy as np
>>> board = cv2.aruco.CharucoBoard((5, 4), 30.0, 22.0, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
>>> cam = RenderCamera(np.array([[500., 0, 160], [0, 500, 120], [0, 0, 1]]), np.array([-0.1, 0.05, 0, 0, 0]),
...                    320, 240, np.eye(4))
>>> T = board_pose_facing(board, 450.0)
>>> image = render_board(cam, board, T, seed=1)
>>> image.shape, image.dtype
((240, 320, 3), dtype('uint8'))
>>> corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(image)
>>> truth = cam.project(transform_points(T, board.getChessboardCorners()[ids.ravel()]))
>>> len(ids), bool(np.abs(corners.reshape(-1, 2) - truth).max() < 0.2)
(12, True)
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from sim_backends.scene.camera import LRUCache, RenderCamera

_SAMPLE_RAY_CACHE: LRUCache[np.ndarray] = LRUCache(6)
_TEXTURE_CACHE: LRUCache["BoardTexture"] = LRUCache(4)

# Texels per square of the drawn board (an integer, so squares have exact edges).
TEXTURE_SQUARE_PX = 160


@dataclass(frozen=True)
class BoardTexture:
    """The board image with a white margin; ``px_per_mm`` and ``margin_mm`` map
    board millimetres to texture pixels: px = (b + margin_mm) · px_per_mm − 0.5."""

    image: np.ndarray
    px_per_mm: float
    margin_mm: float


def board_texture(board: "cv2.aruco.CharucoBoard", margin_squares: float = 0.6) -> BoardTexture:
    """The board as ``generateImage`` draws it (default layout), on white paper."""
    sx, sy = board.getChessboardSize()
    key = (sx, sy, board.getSquareLength(), board.getMarkerLength(), board.getDictionary().bytesList.tobytes(),
           margin_squares)

    def make() -> BoardTexture:
        square = TEXTURE_SQUARE_PX
        drawn = board.generateImage((sx * square, sy * square), marginSize=0)
        margin = int(round(margin_squares * square))
        paper = np.full((sy * square + 2 * margin, sx * square + 2 * margin), 255, np.uint8)
        paper[margin:margin + sy * square, margin:margin + sx * square] = drawn
        px_per_mm = square / board.getSquareLength()
        paper.setflags(write=False)
        return BoardTexture(paper, px_per_mm, margin / px_per_mm)

    return _TEXTURE_CACHE.get_or_make(key, make)


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points through the 4×4 transform ``T``."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    return points @ T[:3, :3].T + T[:3, 3]


def _sample_rays(cam: RenderCamera, supersample: int) -> np.ndarray:
    """(H·s, W·s, 2) float64 undistorted normalized rays of the sub-pixel samples (cached)."""
    def make() -> np.ndarray:
        s = supersample
        offsets = (np.arange(s, dtype=np.float64) + 0.5) / s - 0.5
        u = (np.arange(cam.width, dtype=np.float64)[:, None] + offsets[None, :]).ravel()
        v = (np.arange(cam.height, dtype=np.float64)[:, None] + offsets[None, :]).ravel()
        uu, vv = np.meshgrid(u, v)
        rays = cam.undistort_pixels(np.stack([uu, vv], axis=-1).reshape(-1, 2))
        rays = rays.reshape(cam.height * s, cam.width * s, 2)
        rays.setflags(write=False)
        return rays

    return _SAMPLE_RAY_CACHE.get_or_make(cam.intrinsics_key + bytes([supersample]), make)


def render_board(cam: RenderCamera, board: "cv2.aruco.CharucoBoard", T_world_board: np.ndarray, *,
                 supersample: int = 3, gain: float = 0.85, background: int = 70, blur_sigma_px: float = 0.5,
                 noise_sigma: float = 1.5, seed: int = 0) -> np.ndarray:
    """The 8-bit BGR image ``cam`` takes of the board lying at ``T_world_board``.

    ``gain`` scales the paper's white (lighting), ``background`` is the grey
    outside the paper, ``blur_sigma_px`` a Gaussian lens blur and
    ``noise_sigma`` the sensor noise (grey levels), seeded by ``seed``.
    """
    tex = board_texture(board)
    rays = _sample_rays(cam, supersample)
    T_cam_board = cam.T_cam_world @ np.asarray(T_world_board, np.float64)
    R, origin = T_cam_board[:3, :3], T_cam_board[:3, 3]
    normal = R[:, 2]
    # Ray d = (x, y, 1) meets the plane n·(p − o) = 0 at p = t·d, t = n·o / n·d.
    denom = rays[..., 0] * normal[0] + rays[..., 1] * normal[1] + normal[2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = float(normal @ origin) / denom
    hit = np.isfinite(t) & (t > 0)
    t = np.where(hit, t, 0.0)
    rel = np.stack([rays[..., 0] * t - origin[0], rays[..., 1] * t - origin[1], t - origin[2]], axis=-1)
    bx, by = rel @ R[:, 0], rel @ R[:, 1]
    map_x = ((bx + tex.margin_mm) * tex.px_per_mm - 0.5).astype(np.float32)
    map_y = ((by + tex.margin_mm) * tex.px_per_mm - 0.5).astype(np.float32)
    map_x[~hit] = -1e6
    # Low-pass the texture to the sampling rate at the board's centre (no aliasing of the squares).
    depth = max(float(origin[2]), 1.0)
    samples_per_mm = float(cam.K[0, 0]) * supersample / depth
    texels_per_sample = tex.px_per_mm / samples_per_mm
    texture = tex.image
    if texels_per_sample > 1.0:
        texture = cv2.GaussianBlur(texture, (0, 0), 0.5 * texels_per_sample)
    # Outside the paper the ray sees the grey background.
    sampled = cv2.remap(texture.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_CONSTANT, borderValue=float(background) / gain)
    picture = gain * sampled
    picture = cv2.resize(picture, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
    if blur_sigma_px > 0:
        picture = cv2.GaussianBlur(picture, (0, 0), blur_sigma_px)
    if noise_sigma > 0:
        picture = picture + np.random.default_rng(seed).normal(0.0, noise_sigma, picture.shape)
    grey = np.clip(np.rint(picture), 0, 255).astype(np.uint8)
    return cv2.cvtColor(grey, cv2.COLOR_GRAY2BGR)


def board_pose_facing(board: "cv2.aruco.CharucoBoard", distance_mm: float) -> np.ndarray:
    """T_cam_board of the board centred on the optical axis, facing the camera
    (board x along image u, y along image v) at ``distance_mm``."""
    sx, sy = board.getChessboardSize()
    square = board.getSquareLength()
    T = np.eye(4)
    T[:3, 3] = (-0.5 * sx * square, -0.5 * sy * square, distance_mm)
    return T


def _outline(board: "cv2.aruco.CharucoBoard") -> np.ndarray:
    """(4, 3) outer corners of the chessboard area in Σ_B."""
    sx, sy = board.getChessboardSize()
    w, h = sx * board.getSquareLength(), sy * board.getSquareLength()
    return np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0]], np.float64)


def _rotation(axis_angle: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(axis_angle, np.float64).reshape(3, 1))[0]


def board_in_view(cams: list[RenderCamera], board: "cv2.aruco.CharucoBoard", T_world_board: np.ndarray,
                  margin_px: float = 8.0, max_view_angle_deg: float = 60.0) -> bool:
    """True when every camera sees the whole chessboard area (the calibration
    pose planner's test, :func:`cellctl.calibration.poses.outline_in_image`)."""
    from cellctl.calibration.poses import outline_in_image

    outline = _outline(board)
    return all(outline_in_image(cam.K, cam.dist, (cam.width, cam.height), cam.T_cam_world @ T_world_board,
                                outline, margin_px, max_view_angle_deg) for cam in cams)


def random_board_poses(cams: list[RenderCamera], board: "cv2.aruco.CharucoBoard", count: int, *,
                       distance_mm: tuple[float, float], max_tilt_deg: float = 40.0, seed: int = 0,
                       max_tries: int = 20000) -> list[np.ndarray]:
    """``count`` poses T_world_board, each fully in view of every camera in ``cams``,
    spread over the first camera's image (its centre aimed at a random pixel) at a
    distance drawn from ``distance_mm``, tilted up to ``max_tilt_deg`` about a random
    in-plane axis and turned up to ±30° about its normal — the varied views a
    camera calibration needs."""
    rng = np.random.default_rng(seed)
    first = cams[0]
    sx, sy = board.getChessboardSize()
    half = 0.5 * board.getSquareLength() * np.array([sx, sy, 0.0])
    poses: list[np.ndarray] = []
    for _ in range(max_tries):
        if len(poses) == count:
            break
        uv = rng.uniform([0.1 * first.width, 0.1 * first.height], [0.9 * first.width, 0.9 * first.height])
        ray = first.undistort_pixels(uv[None])[0]
        centre_cam = np.append(ray, 1.0) * rng.uniform(*distance_mm)
        tilt_axis = rng.normal(size=2)
        tilt_axis = np.append(tilt_axis / np.linalg.norm(tilt_axis), 0.0)
        tilt = np.radians(rng.uniform(0.3, 1.0) * max_tilt_deg)
        R_cam_board = _rotation(tilt_axis * tilt) @ _rotation([0, 0, np.radians(rng.uniform(-30, 30))])
        T_cam_board = np.eye(4)
        T_cam_board[:3, :3] = R_cam_board
        T_cam_board[:3, 3] = centre_cam - R_cam_board @ half
        T_world_board = first.T_world_cam @ T_cam_board
        if board_in_view(cams, board, T_world_board):
            poses.append(T_world_board)
    if len(poses) < count:
        raise ValueError(f"found only {len(poses)} of {count} board poses in view of every camera")
    return poses


def random_hand_poses(cams: list[RenderCamera], T_hand_cams: list[np.ndarray], board: "cv2.aruco.CharucoBoard",
                      T_world_board: np.ndarray, count: int, *, distance_mm: tuple[float, float] = (600.0, 780.0),
                      max_tilt_deg: float = 30.0, max_turn_deg: float = 45.0, aim_spread_mm: float = 60.0,
                      seed: int = 0, max_tries: int = 20000) -> list[np.ndarray]:
    """``count`` hand poses T_world_hand from which every camera (``cams[i]``
    mounted at ``T_hand_cams[i]``) sees the whole board lying at ``T_world_board``.

    The hand's z axis aims at a point within ``aim_spread_mm`` of the board's
    centre from a distance drawn from ``distance_mm``, tilted off the board's
    normal by up to ``max_tilt_deg`` about a random axis and turned about its z
    axis by up to ±``max_turn_deg`` — the spread of rotations that a hand–eye
    calibration needs (rotations about different axes)."""
    rng = np.random.default_rng(seed)
    sx, sy = board.getChessboardSize()
    centre = transform_points(T_world_board, [[0.5 * sx * board.getSquareLength(),
                                               0.5 * sy * board.getSquareLength(), 0.0]])[0]
    # Untilted, the hand looks along the board's z (into the board) with x_H along the board's x.
    R_facing = T_world_board[:3, :3]
    poses: list[np.ndarray] = []
    for _ in range(max_tries):
        if len(poses) == count:
            break
        axis = rng.normal(size=2)
        axis = np.append(axis / np.linalg.norm(axis), 0.0)
        tilt = np.radians(rng.uniform(0.0, max_tilt_deg))
        R = R_facing @ _rotation(axis * tilt) @ _rotation([0, 0, np.radians(rng.uniform(-max_turn_deg, max_turn_deg))])
        aim = centre + R_facing @ np.append(rng.uniform(-aim_spread_mm, aim_spread_mm, 2), 0.0)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = aim - R @ [0.0, 0.0, rng.uniform(*distance_mm)]
        placed = [cam.with_pose(T @ T_hand_cam) for cam, T_hand_cam in zip(cams, T_hand_cams)]
        if board_in_view(placed, board, T_world_board):
            poses.append(T)
    if len(poses) < count:
        raise ValueError(f"found only {len(poses)} of {count} hand poses that see the whole board")
    return poses


def boards_lying_on_plane(board: "cv2.aruco.CharucoBoard", T_cam_plane: np.ndarray, count: int, *,
                          thickness_mm: float = 0.0, spread_mm: tuple[float, float] = (200.0, 150.0),
                          max_yaw_deg: float = 40.0, seed: int = 0) -> list[np.ndarray]:
    """``count`` poses T_cam_board of the board lying face up on a plane (the belt):
    ``T_cam_plane`` has the plane's z along its normal pointing away from the camera,
    the board's face ``thickness_mm`` nearer the camera than the plane, its centre
    within ±``spread_mm`` of the plane origin and turned up to ±``max_yaw_deg``."""
    rng = np.random.default_rng(seed)
    sx, sy = board.getChessboardSize()
    half = 0.5 * board.getSquareLength() * np.array([sx, sy, 0.0])
    poses = []
    for _ in range(count):
        T = np.eye(4)
        T[:3, :3] = T_cam_plane[:3, :3] @ _rotation([0.0, 0.0, np.radians(rng.uniform(-max_yaw_deg, max_yaw_deg))])
        centre = transform_points(T_cam_plane, [[*rng.uniform(-np.array(spread_mm), spread_mm), -thickness_mm]])[0]
        T[:3, 3] = centre - T[:3, :3] @ half
        poses.append(T)
    return poses
