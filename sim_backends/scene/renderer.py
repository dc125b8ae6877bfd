"""Render a camera's view of the belt and its items (BGR uint8, deterministic).

Pipeline, all in the final (distorted) pixel grid so that nothing is resampled
twice:

1. every pixel's undistorted ray (cached per camera model) hits the belt plane
   → belt albedo from a periodic green tile shifted by the belt position;
2. per item, inside its image bounding box only: inverse plane homographies
   map the rays onto the item's planes — z = 0 for the soft shadow, a few
   slices 0 < z < thickness for the darker side walls, z = thickness for the
   top print — and cv2.remap samples the item texture (alpha = outline);
3. glints: the lamps mirrored in the bag's wrinkled film, traced from this
   camera's centre (so left and right see them in different places), added
   to the top face;
4. exposure: DN = albedo × spectral gain × lux × 0.30 × vignetting (a fixed
   exposure: 100 lx on white ≈ 30 DN, white clips above ~850 lx), then shot
   noise (the Poisson variance DN / (e⁻ per DN), drawn as a Gaussian of the
   same variance) and Gaussian read noise, rounded and clipped to 8 bits.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import cv2
import numpy as np

from sim_backends.scene import world
from sim_backends.scene.board import draw_board
from sim_backends.scene.camera import LRUCache, RenderCamera
from sim_backends.scene.items import SPEC_STEP_PX, PlacedItem
from sim_backends.scene.lighting import Lighting

DN_PER_LUX = 0.30          # white (albedo 1) at 850 lx → 255 DN: fixed exposure and gain
ELECTRONS_PER_DN = 6.0     # full well ≈ 1500 e⁻: shot noise σ = sqrt(DN / 6) DN
READ_NOISE_DN = 1.2
GLINT_STRENGTH = 1.6       # a lamp mirrored in the bag is far brighter than the cloth
GLINT_ROUGHNESS_DEG = 0.8  # polyethylene film: slightly blurred mirror
SHADOW_DEPTH = 0.5         # darkest shadow takes half the light off the belt
BELT_PX_PER_MM = 2.0
BELT_TILE_X0_MM = world.BELT_CENTRE_X_MM - 700.0   # tile covers x in [-1400, 0) mm
BELT_TILE_WIDTH_MM = 1400.0
BELT_TILE_PERIOD_MM = 300.0                        # the belt pattern repeats along y
BELT_ALBEDO_BGR = (0.16, 0.42, 0.12)
FRAME_ALBEDO_BGR = (0.11, 0.15, 0.11)              # conveyor frame beside the belt


@dataclass(frozen=True, eq=False)
class Scene:
    """What the cameras see: items on the belt, the light, and a noise seed.

    ``belt_position_mm`` shifts the belt's own texture (it moves with the items);
    ``glints=False`` leaves out the bag's specular highlights (ablations, tests);
    ``board`` is a calibration board (:class:`sim_backends.scene.board.PlacedBoard`)
    drawn over the belt and the items, as a sheet laid on top of them.
    """

    items: tuple[PlacedItem, ...] | list[PlacedItem] = ()
    lighting: Lighting = field(default_factory=Lighting)
    seed: int = 0
    belt_position_mm: float = 0.0
    glints: bool = True
    belt_z_mm: float = world.BELT_Z_MM
    board: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "items", tuple(self.items))
        for placed in self.items:
            if not isinstance(placed, PlacedItem):
                raise TypeError(f"Scene.items must be PlacedItem, got {type(placed).__name__}")


def _blur_periodic(noise: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian blur that wraps around (the tile repeats seamlessly)."""
    pad = int(np.ceil(3 * sigma)) + 1
    padded = np.pad(noise, pad, mode="wrap")
    return cv2.GaussianBlur(padded, (0, 0), sigma)[pad:-pad, pad:-pad]


@lru_cache(maxsize=1)
def _belt_tile() -> np.ndarray:
    """Float32 BGR albedo tile: green belt with a fine weave and faint streaks, frame beside it."""
    rng = np.random.default_rng(20260101)
    h = int(BELT_TILE_PERIOD_MM * BELT_PX_PER_MM)
    w = int(BELT_TILE_WIDTH_MM * BELT_PX_PER_MM)
    x_mm = BELT_TILE_X0_MM + (np.arange(w) + 0.5) / BELT_PX_PER_MM
    fine = _blur_periodic(rng.standard_normal((h, w)).astype(np.float32), 0.8)
    streaks = cv2.GaussianBlur(rng.standard_normal((1, w)).astype(np.float32), (0, 0), 3.0)
    blotch = _blur_periodic(rng.standard_normal((h, w)).astype(np.float32), 25.0)
    texture = 1.0 + 0.05 * fine / fine.std() + 0.03 * streaks / streaks.std() + 0.03 * blotch / blotch.std()
    tile = np.empty((h, w, 3), np.float32)
    on_belt = np.abs(x_mm - world.BELT_CENTRE_X_MM) <= world.BELT_WIDTH_MM / 2
    tile[:, on_belt] = BELT_ALBEDO_BGR
    tile[:, ~on_belt] = FRAME_ALBEDO_BGR
    tile *= texture[..., None]
    tile.setflags(write=False)
    return tile


_BELT_GRID_CACHE: LRUCache[tuple[np.ndarray, np.ndarray, np.ndarray]] = LRUCache(16)
_BELT_IMAGE_CACHE: LRUCache[np.ndarray] = LRUCache(3)
_EXPOSURE_CACHE: LRUCache[np.ndarray] = LRUCache(8)


def _belt_grid(cam: RenderCamera, belt_z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World (x, y) where each pixel's ray meets the belt plane, and where it does (cached per pose)."""
    key = cam.intrinsics_key + cam.T_world_cam.tobytes() + np.float64(belt_z).tobytes()
    return _BELT_GRID_CACHE.get_or_make(key, lambda: _intersect_belt(cam, belt_z))


def _intersect_belt(cam: RenderCamera, belt_z: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rays = cam.rays()
    R, c = cam.T_world_cam[:3, :3].astype(np.float32), cam.T_world_cam[:3, 3]
    dx = R[0, 0] * rays[..., 0] + R[0, 1] * rays[..., 1] + R[0, 2]
    dy = R[1, 0] * rays[..., 0] + R[1, 1] * rays[..., 1] + R[1, 2]
    dz = R[2, 0] * rays[..., 0] + R[2, 1] * rays[..., 1] + R[2, 2]
    sees = dz * np.float32(belt_z - c[2]) > 0
    lam = np.where(sees, np.float32(belt_z - c[2]) / np.where(sees, dz, 1.0), 0.0).astype(np.float32)
    return np.float32(c[0]) + lam * dx, np.float32(c[1]) + lam * dy, sees


def _render_belt(cam: RenderCamera, scene: Scene) -> np.ndarray:
    """A fresh (writable) belt albedo image; the last few are cached (fixed cameras repeat)."""
    key = (cam.intrinsics_key + cam.T_world_cam.tobytes()
           + np.float64([scene.belt_z_mm, scene.belt_position_mm]).tobytes())
    return _BELT_IMAGE_CACHE.get_or_make(key, lambda: _read_only(_sample_belt(cam, scene))).copy()


def _read_only(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _sample_belt(cam: RenderCamera, scene: Scene) -> np.ndarray:
    """Belt albedo: the belt plane is a plane, so ray → tile pixel is one homography."""
    rays = cam.rays()
    R, c = cam.T_world_cam[:3, :3], cam.T_world_cam[:3, 3]
    drop = scene.belt_z_mm - c[2]
    # Every ray meets the belt iff the corners of the rays' bounding box do (a half-plane test).
    low, high = rays.reshape(-1, 2).min(axis=0), rays.reshape(-1, 2).max(axis=0)
    corners = np.array([[low[0], low[1], 1], [low[0], high[1], 1], [high[0], low[1], 1], [high[0], high[1], 1]])
    if not np.all((corners @ R[2]) * drop > 0):
        return _sample_belt_per_pixel(cam, scene)
    # X = (c_x (R₂·r) + drop (R₀·r)) / (R₂·r), likewise Y; then to tile pixels (centres at +0.5).
    to_world = np.vstack([c[0] * R[2] + drop * R[0], c[1] * R[2] + drop * R[1], R[2]])
    to_tile = np.array([[BELT_PX_PER_MM, 0, -BELT_TILE_X0_MM * BELT_PX_PER_MM - 0.5],
                        [0, BELT_PX_PER_MM, -scene.belt_position_mm * BELT_PX_PER_MM - 0.5],
                        [0, 0, 1]])
    xy_map = cv2.perspectiveTransform(rays, to_tile @ to_world)
    return cv2.remap(_belt_tile(), xy_map, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


def _sample_belt_per_pixel(cam: RenderCamera, scene: Scene) -> np.ndarray:
    """The general case: some rays miss the belt plane (they stay black)."""
    x, y, sees = _belt_grid(cam, scene.belt_z_mm)
    tile = _belt_tile()
    map_x = (x - np.float32(BELT_TILE_X0_MM)) * np.float32(BELT_PX_PER_MM) - 0.5
    map_y = (y - np.float32(scene.belt_position_mm)) * np.float32(BELT_PX_PER_MM) - 0.5
    albedo = cv2.remap(tile, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    albedo[~sees] = 0.0
    return albedo


def _plane_to_tex(T_cam_item: np.ndarray, height_mm: float, A_item_tex: np.ndarray) -> np.ndarray:
    """3×3 G: normalized camera ray → texture pixel on the item plane z = height_mm."""
    R, t = T_cam_item[:3, :3], T_cam_item[:3, 3]
    M = np.column_stack([R[:, 0], R[:, 1], R[:, 2] * height_mm + t])   # plane (x, y, 1) → ray
    return np.linalg.inv(A_item_tex) @ np.linalg.inv(M)


def _glints(cam: RenderCamera, placed: PlacedItem, lamps: tuple[float, np.ndarray]) -> np.ndarray:
    """Specular glints of the bag on the coarse grid of the item's top face.

    Each grid point mirrors this camera's view ray about the bag's (wrinkled)
    normal and follows it up to the ceiling: where it lands on a lamp, the
    point glints.  The roughness of the film blurs the lamp's edges in
    proportion to the distance travelled.
    """
    item = placed.item
    n = item.normals_coarse
    gh, gw = n.shape[:2]
    cc, rr = np.meshgrid(np.arange(gw) * float(SPEC_STEP_PX), np.arange(gh) * float(SPEC_STEP_PX))
    A = item.A_item_tex
    pts = np.stack([A[0, 0] * cc + A[0, 2], A[1, 1] * rr + A[1, 2],
                    np.full(cc.shape, item.thickness_mm)], axis=-1).reshape(-1, 3)
    T = placed.T_world_item
    pw = pts @ T[:3, :3].T + T[:3, 3]
    nw = n.reshape(-1, 3).astype(np.float64) @ T[:3, :3].T
    view = cam.centre_world - pw
    view /= np.linalg.norm(view, axis=1, keepdims=True)
    mirrored = 2.0 * np.einsum("ij,ij->i", nw, view)[:, None] * nw - view
    lamp_z, rects = lamps
    up = mirrored[:, 2]
    reach = np.where(up > 1e-3, (lamp_z - pw[:, 2]) / np.maximum(up, 1e-3), 0.0)
    hit_x = pw[:, 0] + reach * mirrored[:, 0]
    hit_y = pw[:, 1] + reach * mirrored[:, 1]
    soft = 5.0 + reach * np.radians(GLINT_ROUGHNESS_DEG)
    glint = np.zeros(len(pw))
    for cx, cy, half_x, half_y in rects:
        inside_x = np.clip((half_x - np.abs(hit_x - cx)) / soft + 0.5, 0.0, 1.0)
        inside_y = np.clip((half_y - np.abs(hit_y - cy)) / soft + 0.5, 0.0, 1.0)
        glint += inside_x * inside_y
    glint *= up > 1e-3
    return (GLINT_STRENGTH * np.minimum(glint, 1.0)).reshape(gh, gw).astype(np.float32)


def _draw_item(albedo: np.ndarray, cam: RenderCamera, placed: PlacedItem, rays: np.ndarray,
               lamps: tuple[float, np.ndarray] | None) -> None:
    item = placed.item
    T_cam_item = cam.T_cam_world @ placed.T_world_item
    t = item.thickness_mm
    hx, hy = item.half_extent_mm
    shadow_sigma_mm = 1.5 + 0.15 * t
    margin = 2.5 * shadow_sigma_mm + 2.0
    corners = np.array([[sx * (hx + margin), sy * (hy + margin), z]
                        for sx in (-1, 1) for sy in (-1, 1) for z in (0.0, t)])
    corners_cam = corners @ T_cam_item[:3, :3].T + T_cam_item[:3, 3]
    if (corners_cam[:, 2] < 1.0).any():
        return   # (partly) behind the camera: not a view this cell ever has
    corners_world = corners @ placed.T_world_item[:3, :3].T + placed.T_world_item[:3, 3]
    pix = cam.project(corners_world)
    u0, v0 = np.floor(pix.min(axis=0)).astype(int) - 2
    u1, v1 = np.ceil(pix.max(axis=0)).astype(int) + 3
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, cam.width), min(v1, cam.height)
    if u0 >= u1 or v0 >= v1:
        return
    roi_rays = np.ascontiguousarray(rays[v0:v1, u0:u1])
    roi = albedo[v0:v1, u0:u1]
    A = item.A_item_tex
    tex = item.texture
    mask = np.ascontiguousarray(tex[..., 3])

    def tex_map(height_mm: float) -> np.ndarray:
        """(h, w, 2) texture pixel that each ROI pixel sees on the plane z = height_mm."""
        return cv2.perspectiveTransform(roi_rays, _plane_to_tex(T_cam_item, height_mm, A))

    def sample(image: np.ndarray, xy_map: np.ndarray) -> np.ndarray:
        return cv2.remap(image, xy_map, None, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    # Soft shadow on the belt: the footprint, blurred (lamps on both sides).
    px_per_mm = cam.K[0, 0] / max(float(T_cam_item[2, 3]), 1.0)
    bottom_map = tex_map(0.0)
    footprint = sample(mask, bottom_map)
    shadow = cv2.GaussianBlur(footprint, (0, 0), max(shadow_sigma_mm * px_per_mm, 0.5))
    roi *= (1.0 - SHADOW_DEPTH * np.clip(1.6 * shadow, 0.0, 1.0))[..., None]
    camera_in_item = np.linalg.inv(T_cam_item)[:3, 3]
    top_map = tex_map(t)
    sees_top = camera_in_item[2] > t      # else the camera is below the top plane
    top = sample(tex, top_map) if sees_top else None
    if t > 0:
        _draw_walls(roi, roi_rays, footprint, top, item, T_cam_item, pix)
    if top is None:
        return
    alpha = top[..., 3:4]
    colour = top[..., :3]
    if lamps is not None:
        glint = sample(_glints(cam, placed, lamps), top_map * np.float32(1.0 / SPEC_STEP_PX))
        colour = colour + glint[..., None]
    roi += alpha * (colour - roi)


def _draw_walls(roi: np.ndarray, roi_rays: np.ndarray, footprint: np.ndarray, top: np.ndarray | None,
                item, T_cam_item: np.ndarray, corner_pixels: np.ndarray) -> None:
    """The side walls: slices of the outline from the belt up to the top.

    Only pixels near the outline, not hidden behind the top face, can show a
    wall; they are gathered first.  Where a ray meets the plane z = h moves
    linearly with h, so each slice's map is a blend of the bottom and top maps.
    A wall is a little lighter near the top (the lamps are above): each pixel
    keeps the highest slice it sees.
    """
    t = item.thickness_mm
    parallax_px = float(np.max(np.hypot(*(corner_pixels[1::2] - corner_pixels[0::2]).T)))
    slices = int(np.clip(np.ceil(parallax_px / 1.5), 1, 32))
    # Every slice lies within the parallax of both the bottom and the top outline.
    kernel = np.ones((2 * int(np.ceil(parallax_px)) + 3,) * 2, np.uint8)
    band = cv2.dilate((footprint > 0).astype(np.uint8), kernel).astype(bool)
    if top is not None:
        band &= cv2.dilate((top[..., 3] > 0).astype(np.uint8), kernel).astype(bool)
        band &= top[..., 3] < 0.999
    rows, cols = np.nonzero(band)
    if len(rows) == 0:
        return
    rays = np.ascontiguousarray(roi_rays[rows, cols]).reshape(-1, 1, 2)
    A = item.A_item_tex
    bottom_map = cv2.perspectiveTransform(rays, _plane_to_tex(T_cam_item, 0.0, A))
    top_map = cv2.perspectiveTransform(rays, _plane_to_tex(T_cam_item, t, A))
    mask = np.ascontiguousarray(item.texture[..., 3])
    cover = footprint[rows, cols].reshape(-1, 1).copy()
    height = np.zeros_like(cover)
    for k in range(1, slices):
        f = k / slices
        a = cv2.remap(mask, cv2.addWeighted(bottom_map, 1.0 - f, top_map, f, 0.0), None, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        cv2.max(cover, a, dst=cover)
        cv2.max(height, cv2.multiply(a, f), dst=height)
    colour = (0.65 + 0.35 * height) * item.side_bgr
    pixels = roi[rows, cols]
    roi[rows, cols] = pixels + cover * (colour - pixels)


def render(cam: RenderCamera, scene: Scene, *, noise: bool = True) -> np.ndarray:
    """The (height, width, 3) BGR uint8 image ``cam`` takes of ``scene``.

    Deterministic for a given ``scene.seed`` and camera (model and pose);
    ``noise=False`` gives the noiseless expected image (for geometry tests).
    """
    albedo = _render_belt(cam, scene)
    rays = cam.rays()
    lamps = scene.lighting.lamps_world(scene.belt_z_mm)
    # Painter's order: farthest top surface first.
    T_cw = cam.T_cam_world
    order = sorted(scene.items, key=lambda p: -float((T_cw @ p.T_world_item @ [0, 0, p.item.thickness_mm, 1])[2]))
    for placed in order:
        _draw_item(albedo, cam, placed, rays, lamps if scene.glints else None)
    if scene.board is not None:
        draw_board(albedo, cam, scene.board)
    signal = np.multiply(albedo, _exposure_map(cam, scene.lighting), out=albedo)
    if noise:
        # Shot noise has variance DN / (e⁻ per DN); read noise adds READ_NOISE_DN².
        # On one-channel views: OpenCV's scalars (addWeighted's gamma, randn's
        # mean and σ) apply to the first channel only of a multi-channel array.
        h, w = signal.shape[:2]
        flat = signal.reshape(h, -1)
        sigma = cv2.sqrt(cv2.addWeighted(flat, 1.0 / ELECTRONS_PER_DN, flat, 0.0, READ_NOISE_DN ** 2))
        normal = np.empty_like(flat)
        cv2.setRNGSeed(int(np.random.default_rng([scene.seed & 0xFFFFFFFF, cam.seed_key]).integers(1, 2**31)))
        cv2.randn(normal, 0.0, 1.0)
        flat += sigma * normal
    return cv2.convertScaleAbs(cv2.max(signal, 0.0))   # rounds and saturates at 255


def _exposure_map(cam: RenderCamera, lighting: Lighting) -> np.ndarray:
    """(h, w, 3) DN per unit albedo: spectral gain × lux × DN_PER_LUX × vignetting."""
    key = cam.intrinsics_key + lighting.source.encode() + np.float64(lighting.lux).tobytes()

    def make() -> np.ndarray:
        gain = lighting.channel_gains * np.float32(lighting.lux * DN_PER_LUX)
        return _read_only(np.ascontiguousarray(cam.vignetting()[..., None] * gain, dtype=np.float32))

    return _EXPOSURE_CACHE.get_or_make(key, make)
