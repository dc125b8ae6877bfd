"""Items on the belt: a cloth in a plastic bag, as a textured slab.

An item's frame: origin at the centre of its bottom face (on the belt), z up
(out of the belt), x along the texture's columns, y against the texture's rows
— so that an item with θ = 0 under the straight-down model camera (image u =
world x, v = world −y) shows its print upright.  The top surface, which the
suction pads touch, is the plane z = thickness_mm.

>>> item = Item.from_texture("astronaut", size_mm=(140, 170), thickness_mm=10, seed=1)
>>> item.texture.shape[2], item.thickness_mm
(4, 10.0)
>>> bool(np.array_equal(item.texture, Item.from_texture("astronaut", (140, 170), 10, seed=1).texture))
True
>>> PlacedItem(item, x_mm=-700, y_mm=-900, theta_deg=90).T_world_item[:3, 3].tolist()
[-700.0, -900.0, -180.0]
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from sim_backends.scene import textures, world

PX_PER_MM = 2.0          # texture resolution; cameras see ~1.2 px/mm, so no visible blur
SPEC_STEP_PX = 4         # glints are computed on a coarser grid (every 4 texture px = 2 mm)
_PAD_PX = 3              # empty border so that the outline's anti-aliasing fits
_BAG_HAZE = 0.05         # the bag's film adds a little white and takes a little contrast
_BAG_TRANSMISSION = 0.90


@dataclass(frozen=True, eq=False)
class Item:
    """A unique cloth: ``texture`` is float32 (h, w, 4) BGR albedo + alpha (the outline).

    ``normals_coarse`` (gh, gw, 3) are the bag's wrinkled surface normals in the
    item frame on the coarse glint grid.
    """

    name: str
    size_mm: tuple[float, float]
    thickness_mm: float
    seed: int
    texture: np.ndarray = field(repr=False)
    normals_coarse: np.ndarray = field(repr=False)
    side_bgr: np.ndarray = field(repr=False)

    @classmethod
    def from_texture(cls, texture: str, size_mm: tuple[float, float], thickness_mm: float,
                     seed: int = 0, name: str | None = None) -> "Item":
        """A cloth of ``size_mm`` (along item x, item y) with the print ``texture``.

        The outline is a rounded rectangle with a seed-determined wobble (a soft
        cloth in a bag, not a perfect rectangle) whose extent is about ``size_mm``.
        """
        width_mm, height_mm = (float(s) for s in size_mm)
        if not (10.0 <= width_mm <= 2000.0 and 10.0 <= height_mm <= 2000.0):
            raise ValueError(f"size_mm must be in [10, 2000] mm, got {size_mm}")
        if not (0.0 <= float(thickness_mm) <= 500.0):
            raise ValueError(f"thickness_mm must be in [0, 500] mm, got {thickness_mm}")
        rng = np.random.default_rng([seed, 7])
        w_px = int(np.ceil(width_mm * PX_PER_MM)) + 2 * _PAD_PX
        h_px = int(np.ceil(height_mm * PX_PER_MM)) + 2 * _PAD_PX
        # Keep both sizes a multiple of the glint grid so that the grids line up.
        w_px += (-w_px) % SPEC_STEP_PX
        h_px += (-h_px) % SPEC_STEP_PX
        x_mm, y_mm = _item_coords(w_px, h_px)
        alpha = _outline_alpha(x_mm, y_mm, width_mm, height_mm, rng)
        height_field = _wrinkles(h_px, w_px, rng)                       # mm
        print_bgr = textures.make(texture, w_px, h_px, PX_PER_MM, seed)
        # Wrinkles shade the print a little (a fixed overhead light) ...
        gy, gx = np.gradient(height_field, 1.0 / PX_PER_MM)
        shade = np.clip(1.0 - 0.8 * (np.abs(gx) + np.abs(gy)), 0.75, 1.0).astype(np.float32)
        top = print_bgr * shade[..., None] * _BAG_TRANSMISSION + _BAG_HAZE
        tex = np.dstack([top, alpha]).astype(np.float32)
        # ... and tilt the bag's normals, which scatter the glints.
        step = SPEC_STEP_PX
        normals = np.dstack([-gx[::step, ::step], +gy[::step, ::step], np.ones_like(gx[::step, ::step])])
        normals /= np.linalg.norm(normals, axis=2, keepdims=True)
        inside = alpha > 0.5
        mean_bgr = top[inside].mean(axis=0) if inside.any() else top.reshape(-1, 3).mean(axis=0)
        side = (0.5 * mean_bgr).astype(np.float32)   # folded edges in shadow: darker walls
        return cls(name or texture, (width_mm, height_mm), float(thickness_mm), int(seed),
                   tex, normals.astype(np.float32), side)

    @classmethod
    def from_arrays(cls, bgr: np.ndarray, alpha: np.ndarray | None = None, thickness_mm: float = 10.0,
                    name: str = "custom", side_bgr=None) -> "Item":
        """An item from a float BGR albedo image at PX_PER_MM (2 px/mm) and an
        optional alpha outline (default: the whole image); a flat bag, no haze.

        Made for exact tests: texture pixel (col, row) sits at item
        ((col − (w−1)/2) / 2, −(row − (h−1)/2) / 2) mm.  The image size must
        be a multiple of SPEC_STEP_PX (4) in both directions.
        """
        bgr = np.asarray(bgr, dtype=np.float32)
        h_px, w_px = bgr.shape[:2]
        if bgr.ndim != 3 or bgr.shape[2] != 3 or h_px % SPEC_STEP_PX or w_px % SPEC_STEP_PX:
            raise ValueError(f"bgr must be (h, w, 3) with h and w multiples of {SPEC_STEP_PX}")
        alpha = np.ones((h_px, w_px), np.float32) if alpha is None else np.asarray(alpha, np.float32)
        normals = np.zeros((h_px // SPEC_STEP_PX, w_px // SPEC_STEP_PX, 3), np.float32)
        normals[..., 2] = 1.0
        side = np.asarray(side_bgr if side_bgr is not None else 0.5 * bgr.reshape(-1, 3).mean(axis=0), np.float32)
        return cls(name, (w_px / PX_PER_MM, h_px / PX_PER_MM), float(thickness_mm), 0,
                   np.dstack([bgr, alpha]).astype(np.float32), normals, side)

    def deformed(self, amplitude_mm: float, seed: int = 0, wavelength_mm: float = 60.0) -> "Item":
        """The same cloth after a smooth in-plane warp (it slid and creased in
        its bag between the model photo and the pick): print, outline and
        glint normals displaced by a random field of about ``wavelength_mm``
        whose largest displacement is ``amplitude_mm``, with no rigid part:
        over the cloth its mean shift and mean turn are zero, so the pose of
        the cloth as a whole (Σ_M) is the undeformed one."""
        if not 0.0 <= amplitude_mm <= 50.0:
            raise ValueError(f"amplitude_mm must be in [0, 50], got {amplitude_mm}")
        h_px, w_px = self.texture.shape[:2]
        rng = np.random.default_rng([seed, 13])
        sigma = wavelength_mm / 4.0 * PX_PER_MM
        field_px = [cv2.GaussianBlur(rng.standard_normal((h_px, w_px)).astype(np.float32), (0, 0), sigma)
                    for _ in range(2)]
        inside = self.texture[..., 3] > 0.5
        cols, rows = np.meshgrid(np.arange(w_px, dtype=np.float32), np.arange(h_px, dtype=np.float32))
        x, y = cols - (w_px - 1) / 2.0, rows - (h_px - 1) / 2.0
        fx, fy = (f - float(f[inside].mean()) for f in field_px)
        # The mean turn (least squares, small angles): ω = Σ (x dy − y dx) / Σ (x² + y²).
        omega = float((x * fy - y * fx)[inside].sum() / max(float((x * x + y * y)[inside].sum()), 1e-9))
        field_px = [fx + omega * y, fy - omega * x]
        peak = max(float(np.hypot(*field_px)[inside].max()), 1e-9)
        du, dv = (f * np.float32(amplitude_mm * PX_PER_MM / peak) for f in field_px)
        # A point of the print moves by (du, dv): the new texture samples the old one there minus it.
        texture = cv2.remap(self.texture, cols - du, rows - dv, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        step = SPEC_STEP_PX
        normals = cv2.remap(self.normals_coarse, (cols - du)[::step, ::step] / step, (rows - dv)[::step, ::step] / step,
                            cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        normals /= np.maximum(np.linalg.norm(normals, axis=2, keepdims=True), 1e-6)
        return Item(self.name, self.size_mm, self.thickness_mm, self.seed, texture.astype(np.float32),
                    normals.astype(np.float32), self.side_bgr)

    @property
    def A_item_tex(self) -> np.ndarray:
        """3×3: texture pixel (col, row, 1) → item plane point (x_mm, y_mm, 1)."""
        h_px, w_px = self.texture.shape[:2]
        cx, cy = (w_px - 1) / 2.0, (h_px - 1) / 2.0
        return np.array([[1 / PX_PER_MM, 0, -cx / PX_PER_MM],
                         [0, -1 / PX_PER_MM, cy / PX_PER_MM],
                         [0, 0, 1]])

    @property
    def half_extent_mm(self) -> tuple[float, float]:
        h_px, w_px = self.texture.shape[:2]
        return (w_px / 2.0 / PX_PER_MM, h_px / 2.0 / PX_PER_MM)


def _item_coords(w_px: int, h_px: int) -> tuple[np.ndarray, np.ndarray]:
    cols, rows = np.meshgrid(np.arange(w_px, dtype=np.float32), np.arange(h_px, dtype=np.float32))
    return (cols - (w_px - 1) / 2) / PX_PER_MM, -(rows - (h_px - 1) / 2) / PX_PER_MM


def _outline_alpha(x: np.ndarray, y: np.ndarray, width: float, height: float,
                   rng: np.random.Generator) -> np.ndarray:
    """Anti-aliased mask of a rounded rectangle whose edge wobbles by a few mm;
    stretched so that its extent is ``width`` × ``height``."""
    wobble = 0.025 * min(width, height)
    radius = 0.15 * min(width, height)
    harmonics = [(k, rng.uniform(0.2, 1.0) / k, rng.uniform(0, 2 * np.pi)) for k in range(2, 8)]

    def signed_distance(sx: float, sy: float) -> np.ndarray:
        xs, ys = x * sx, y * sy
        qx, qy = np.abs(xs) - (width / 2 - radius), np.abs(ys) - (height / 2 - radius)
        outside = np.hypot(np.maximum(qx, 0), np.maximum(qy, 0))
        sdf = outside + np.minimum(np.maximum(qx, qy), 0) - radius     # negative inside
        angle = np.arctan2(ys / height, xs / width)
        edge = sum(a * np.cos(k * angle + phase) for k, a, phase in harmonics)
        edge *= wobble / max(float(np.abs(edge).max()), 1e-6)
        return sdf - edge     # a few low harmonics: bulges and dents, no spikes

    sx = sy = 1.0
    for _ in range(3):        # stretch until the outline spans the nominal size
        inside = signed_distance(sx, sy) < 0
        half_x = float(np.ptp(x[inside])) / 2 + 0.5 / PX_PER_MM
        half_y = float(np.ptp(y[inside])) / 2 + 0.5 / PX_PER_MM
        sx *= half_x / (width / 2)
        sy *= half_y / (height / 2)
    return np.clip(0.5 - signed_distance(sx, sy) * PX_PER_MM, 0.0, 1.0).astype(np.float32)


def _wrinkles(h_px: int, w_px: int, rng: np.random.Generator) -> np.ndarray:
    """A smooth random height field (mm): the bag's folds ~30 mm apart, slopes of ~5°."""
    noise = rng.standard_normal((h_px, w_px)).astype(np.float32)
    field_mm = cv2.GaussianBlur(noise, (0, 0), 12.0 * PX_PER_MM)
    return field_mm * (1.2 / max(float(field_mm.std()), 1e-6))


def _rot_z(theta_rad: float) -> np.ndarray:
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@dataclass(frozen=True, eq=False)
class PlacedItem:
    """An item lying on the belt: its centre at world (x_mm, y_mm), turned by
    θ about the belt normal — or any 4×4 ``T_world_item`` (tilted, 6-DOF)."""

    item: Item
    x_mm: float = 0.0
    y_mm: float = 0.0
    theta_deg: float = 0.0
    T_world_item: np.ndarray | None = None
    belt_z_mm: float = world.BELT_Z_MM

    def __post_init__(self) -> None:
        if self.T_world_item is None:
            T = np.eye(4)
            T[:3, :3] = _rot_z(np.radians(self.theta_deg))
            T[:3, 3] = (self.x_mm, self.y_mm, self.belt_z_mm)
        else:
            T = np.asarray(self.T_world_item, dtype=float)
            if T.shape != (4, 4):
                raise ValueError(f"T_world_item must be 4x4, got {T.shape}")
        object.__setattr__(self, "T_world_item", T)

    def moved(self, dx_mm: float = 0.0, dy_mm: float = 0.0, dtheta_deg: float = 0.0) -> "PlacedItem":
        """The same item after a rigid planar motion: turned by dθ about its own
        centre's vertical, then shifted by (dx, dy) in the world."""
        T = self.T_world_item.copy()
        T[:3, :3] = _rot_z(np.radians(dtheta_deg)) @ T[:3, :3]
        T[:3, 3] += (dx_mm, dy_mm, 0.0)
        return PlacedItem(self.item, T_world_item=T)

    @property
    def top_z_mm(self) -> float:
        """World z of the top surface's centre."""
        return float((self.T_world_item @ [0, 0, self.item.thickness_mm, 1])[2])


# Table 1 of the cloth paper (000_…): size (mm × mm) and thickness (mm) of
# cloths No.1–No.12.  The prints are ours: photographs and procedural prints,
# none of them the belt's green (those are in `textures` for harder tests).
TABLE_1 = (
    ((140, 170), 10, "astronaut"),
    ((145, 145), 10, "coffee"),
    ((200, 200), 5, "colorwheel"),
    ((190, 200), 5, "plaid"),
    ((150, 150), 15, "chelsea"),
    ((200, 150), 13, "stripes"),
    ((130, 130), 14, "rocket"),
    ((190, 200), 5, "dots"),
    ((130, 205), 15, "immunohistochemistry"),
    ((205, 125), 10, "plain_red"),
    ((200, 260), 30, "denim"),
    ((220, 260), 40, "retina"),
)


def benchmark_items(seed: int = 0) -> list[Item]:
    """The 12 cloths of Table 1, No.1 first, each with its own print."""
    return [Item.from_texture(texture, size, thickness, seed=seed + number, name=f"No.{number}")
            for number, (size, thickness, texture) in enumerate(TABLE_1, start=1)]
