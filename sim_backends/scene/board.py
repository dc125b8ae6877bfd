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
    map_x, map_y, depth = _texture_maps(cam, tex, T_world_board, rays)
    texture = _low_passed(tex, cam, depth, supersample)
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


# Albedo of the printed board: the paper's white and the toner's black.
PAPER_ALBEDO = 0.85
TONER_ALBEDO = 0.04


@dataclass(frozen=True, eq=False)
class PlacedBoard:
    """A board lying in the world at ``T_world_board`` (Σ_B of the module docstring)."""

    board: "cv2.aruco.CharucoBoard"
    T_world_board: np.ndarray


def lying_on_belt(board: "cv2.aruco.CharucoBoard", centre_xy_mm: tuple[float, float], belt_z_mm: float, *,
                  yaw_deg: float = 0.0, thickness_mm: float = 0.0) -> PlacedBoard:
    """The board face up on the belt: its centre at ``centre_xy_mm``, its face
    ``thickness_mm`` above the belt, Σ_B's x turned ``yaw_deg`` from world x about world z
    (z_B points down into the belt, so y_B runs along world −y at yaw 0)."""
    sx, sy = board.getChessboardSize()
    half = 0.5 * board.getSquareLength() * np.array([sx, sy, 0.0])
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.diag([1.0, -1.0, -1.0])
    T[:3, 3] = np.array([centre_xy_mm[0], centre_xy_mm[1], belt_z_mm + thickness_mm]) - T[:3, :3] @ half
    return PlacedBoard(board, T)


def board_albedo(cam: RenderCamera, placed: PlacedBoard, supersample: int = 2
                 ) -> tuple[tuple[int, int, int, int], np.ndarray, np.ndarray] | None:
    """The board in ``cam``'s image as albedo: ((u0, v0, u1, v1), albedo, coverage), both
    (v1 − v0, u1 − u0) float32 over the paper's bounding box (coverage: the fraction of each
    pixel the paper covers); None when the paper is not in the image.  Sampled like
    :func:`render_board` (``supersample``² rays per pixel, averaged)."""
    board, tex = placed.board, board_texture(placed.board)
    sx, sy = board.getChessboardSize()
    m = tex.margin_mm
    w, h = sx * board.getSquareLength(), sy * board.getSquareLength()
    paper = np.array([[-m, -m, 0], [w + m, -m, 0], [w + m, h + m, 0], [-m, h + m, 0]], np.float64)
    in_cam = transform_points(cam.T_cam_world @ placed.T_world_board, paper)
    if np.all(in_cam[:, 2] <= 0):
        return None
    if np.all(in_cam[:, 2] > 1.0):
        uv = cam.project(transform_points(placed.T_world_board, paper))
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 2
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 3
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, cam.width), min(v1, cam.height)
    else:  # the paper reaches behind the camera: every pixel may see it
        u0, v0, u1, v1 = 0, 0, cam.width, cam.height
    if u1 <= u0 or v1 <= v0:
        return None
    s = supersample
    rays = _sample_rays(cam, s)[v0 * s:v1 * s, u0 * s:u1 * s]
    map_x, map_y, depth = _texture_maps(cam, tex, placed.T_world_board, rays)
    texture = _low_passed(tex, cam, depth, s)
    ink = cv2.remap(texture.astype(np.float32), map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=0.0)
    cover = cv2.remap(np.ones(tex.image.shape, np.float32), map_x, map_y, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0.0)
    size = (u1 - u0, v1 - v0)
    coverage = cv2.resize(cover, size, interpolation=cv2.INTER_AREA)
    shade = cv2.resize(ink, size, interpolation=cv2.INTER_AREA)  # paper-weighted texel value
    albedo = TONER_ALBEDO * coverage + (PAPER_ALBEDO - TONER_ALBEDO) * shade / 255.0
    with np.errstate(divide="ignore", invalid="ignore"):
        albedo = np.where(coverage > 1e-6, albedo / np.maximum(coverage, 1e-6), 0.0).astype(np.float32)
    return (int(u0), int(v0), int(u1), int(v1)), albedo, coverage


def draw_board(albedo: np.ndarray, cam: RenderCamera, placed: PlacedBoard, supersample: int = 2) -> None:
    """Paint the board over the (h, w, 3) float32 ``albedo`` of a scene (in place): it lies on top."""
    drawn = board_albedo(cam, placed, supersample)
    if drawn is None:
        return
    (u0, v0, u1, v1), grey, coverage = drawn
    roi = albedo[v0:v1, u0:u1]
    c = coverage[..., None]
    roi *= 1.0 - c
    roi += c * grey[..., None]


def _texture_maps(cam: RenderCamera, tex: BoardTexture, T_world_board: np.ndarray, rays: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, float]:
    """cv2.remap maps into the board texture for ``rays`` (…, 2), and the board's depth."""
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
    return map_x, map_y, max(float(origin[2]), 1.0)


def _low_passed(tex: BoardTexture, cam: RenderCamera, depth_mm: float, supersample: int) -> np.ndarray:
    """The texture low-passed to the sampling rate at ``depth_mm`` (no aliasing of the squares)."""
    samples_per_mm = float(cam.K[0, 0]) * supersample / depth_mm
    texels_per_sample = tex.px_per_mm / samples_per_mm
    if texels_per_sample > 1.0:
        return cv2.GaussianBlur(tex.image, (0, 0), 0.5 * texels_per_sample)
    return tex.image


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
