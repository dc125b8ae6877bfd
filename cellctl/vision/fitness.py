"""Fitness of a pose: Eqs. 5–7 of the cloth paper, and the refinement score.

Eq. 5: F(φ) = (F_L(φ) + F_R(φ)) / 2, each camera summing the votes of the
projected S_in and S_out dots.

Eq. 6 (a dot of S_in):  +2 if |H_I − H_M| ≤ 30, else −0.005 if the image hue
    there is the background's, else 0.
Eq. 7 (a dot of S_out): +0.1 if the image hue there is the background's
    (|H̄_B − H_I| ≤ 20), else −0.5.

Reading of the printed conditions: Eqs. 6 and 7 print |H̄_B − H_M| (the
*model* hue against the background), but the text under them explains that the
votes mean "the model's point lies on the green background" (case B) and "the
strip overlaps the green background" (case C), i.e. the *image* hue H_I at the
projected point equals H̄_B.  We implement that reading.

Hue scale: the paper does not state one; the tolerances 30 and 20 are taken in
degrees (0–360), OpenCV's 8-bit hue × 2.  A pixel whose saturation or value is
below the thresholds has no reliable hue: it is never "background", and an
achromatic model dot (grey/white/black cloth) matches an achromatic image pixel
instead of comparing hues.  Dots projected outside an image vote 0.

Images are first cleared of small specular glints (grey opening): a glint is
where the bag reflects a lamp, different in each camera, so it can only mislead.

Refinement score: per camera, the normalised cross-correlation (per colour
channel, mean of the three) between the model dots' colours and the blurred
image sampled bilinearly at the projected dots, S_in and S_out together — smooth
in the pose and invariant to the gain and offset that lighting changes cause.
Dots on the bag's larger glints (white top-hat) weigh 0.

Outline term (:meth:`StereoScorer.outline_distance`): the model's outline,
resampled every 3 mm, projected into both images, and the mean distance
(capped at 8 px) to the belt/not-belt boundary there.  The refinement
maximises NCC − 0.2/px × this: the irregular outline breaks the symmetry of a
plain print (turns by 180°) and pins x, y, z where the print has no texture.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cellctl.vision import kernels
from cellctl.vision.camera import PinholeCamera
from cellctl.vision.glints import glint_mask, remove_glints
from cellctl.vision.hue import circular_difference_deg
from cellctl.vision.model_file import DotSet, PhotoModel
from cellctl.vision.segmentation import belt_value
from cellctl.vision.rectify import Rectifier, scaled_kernel


class FitnessConstants(BaseModel):
    """The votes and tolerances of Eqs. 6–7 (defaults are the paper's)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    inner_match: float = Field(2.0, description="Eq. 6: image hue matches the model hue")
    inner_on_background: float = Field(-0.005, description="Eq. 6: model dot lies on the belt")
    inner_hue_tolerance_deg: float = Field(30.0, gt=0, le=180)
    outer_on_background: float = Field(0.1, description="Eq. 7: strip dot lies on the belt")
    outer_otherwise: float = Field(-0.5, description="Eq. 7: strip dot lies on cloth or elsewhere")
    outer_hue_tolerance_deg: float = Field(20.0, gt=0, le=180)
    saturation_min: int = Field(40, ge=0, le=255, description="below: no reliable hue")
    value_min_fraction: float = Field(0.2, ge=0, lt=1, description="below this × the belt's value: no reliable hue")
    blur_sigma_px: float = Field(2.0, gt=0, description="blur of the images for the refinement score")
    hue_glint_size_px: int = Field(5, ge=0, description="glints smaller than this are removed before the hue votes")
    glint_size_px: int = Field(9, ge=0, description="... and before the refinement score (0: off)")
    glint_tophat_px: int = Field(15, ge=0, description="larger glints (white top-hat) weigh 0 in the NCC (0: off)")
    glint_fraction: float = Field(0.6, gt=0, description="see glints.glint_mask")
    outline_step_mm: float = Field(3.0, gt=0, description="spacing of the outline points of the chamfer term")
    outline_truncation_px: float = Field(8.0, gt=0, description="chamfer distances are capped here")
    image_scale: float = Field(
        0.5, gt=0, le=1, description="images are undistorted at this fraction of their size before scoring; "
        "pixel sizes above are full-resolution pixels"
    )

    def max_fitness(self, n_inner: int, n_outer: int) -> float:
        """F when every dot is visible and votes its best (per camera, hence per Eq. 5)."""
        return self.inner_match * n_inner + self.outer_on_background * n_outer


# Image pixels are coded by their 8-bit OpenCV hue (0–179), or ACHROMATIC when
# saturation or value is too low for the hue to mean anything.  Every vote of
# Eqs. 6–7 is a function of (model dot class, image code), so it is one lookup.
ACHROMATIC = 180
OUTSIDE = 181  # a working pixel whose source lies off the sensor: votes 0 (like an invisible dot)
N_CODES = 182


def hue_codes(hsv: np.ndarray, background_hue_deg: float, constants: "FitnessConstants",
              belt_value_dn: float | None = None) -> np.ndarray:
    """(H, W) uint8 code of each pixel: hue/2 (0–179) or ACHROMATIC.

    The value threshold is a fraction of this image's belt value, so a fixed
    exposure from 100 to 1300 lx is handled alike."""
    if belt_value_dn is None:
        belt_value_dn = belt_value(hsv, background_hue_deg, constants.saturation_min)
    value_min = constants.value_min_fraction * belt_value_dn
    chromatic = (hsv[..., 1] >= constants.saturation_min) & (hsv[..., 2] >= value_min)
    return np.where(chromatic, hsv[..., 0], np.uint8(ACHROMATIC)).astype(np.uint8)


def vote_tables(background_hue_deg: float, constants: "FitnessConstants") -> tuple[np.ndarray, np.ndarray]:
    """Eq. 6 table (dot class, image code) → vote, and Eq. 7 table (image code) → vote.

    Dot class and image code are both hue/2 or ACHROMATIC.  A chromatic dot
    matches a chromatic pixel within the hue tolerance; an achromatic dot
    matches an achromatic pixel.  "On the background" (Eq. 6 case B, Eq. 7
    case C) is judged on the image pixel (see the module docstring).
    """
    c = constants
    hue = np.arange(180, dtype=np.float32) * 2.0
    to_background = circular_difference_deg(hue, background_hue_deg)
    background_in = np.append(to_background <= c.inner_hue_tolerance_deg, False)
    background_out = np.append(to_background <= c.outer_hue_tolerance_deg, False)
    pairwise = circular_difference_deg(hue[:, None] - hue[None, :], 0.0)
    match = np.zeros((N_CODES, N_CODES), bool)
    match[:180, :180] = pairwise <= c.inner_hue_tolerance_deg
    match[ACHROMATIC, ACHROMATIC] = True
    background_in = np.append(background_in, False)
    inner = np.where(match, c.inner_match, np.where(background_in[None, :], c.inner_on_background, 0.0))
    outer = np.where(np.append(background_out, False), c.outer_on_background, c.outer_otherwise)
    inner[:, OUTSIDE] = outer[OUTSIDE] = 0.0
    return inner.astype(np.float32), outer.astype(np.float32)


@dataclass
class ImageFeatures:
    """One hand-camera image, preprocessed once for every pose evaluated on it."""

    code: np.ndarray  # (H*W,) uint8 hue code (see hue_codes)
    blurred: np.ndarray  # (H, W, 4) uint8 blurred B, G, R and the dot weight × 255 (0 on glints) for the NCC
    width: int
    height: int
    edge_distance: np.ndarray | None = None  # (H, W, 1) float32 px to the nearest belt/not-belt boundary, capped
    belt_value: float = 0.0  # median HSV value of the belt (0–255): how much light this image got
    noise_variance: np.ndarray | None = None  # (3,) DN² of the sensor noise left in ``blurred``, per channel

    @classmethod
    def from_bgr(cls, image: np.ndarray, background_hue_deg: float, constants: FitnessConstants,
                 outside: np.ndarray | None = None, scale: float = 1.0) -> "ImageFeatures":
        """Preprocess one (already rectified) image; ``scale`` converts the
        constants' full-resolution pixel sizes, ``outside`` marks pixels that see nothing."""
        h, w = image.shape[:2]
        rectified = image
        hsv = cv2.cvtColor(remove_glints(image, scaled_kernel(constants.hue_glint_size_px, scale)), cv2.COLOR_BGR2HSV)
        belt = belt_value(hsv, background_hue_deg, constants.saturation_min)
        # Larger glints weigh 0 in the NCC: they move with the viewpoint, and on a
        # plain cloth they would dominate its variance.
        weight = 255 - glint_mask(image, belt, scaled_kernel(constants.glint_tophat_px, scale), constants.glint_fraction,
                                  dilation_px=scaled_kernel(5, scale))
        image = remove_glints(image, scaled_kernel(constants.glint_size_px, scale))
        # Blur in uint8 (3× faster than float32), then float for sub-pixel sampling.
        # A ±2σ kernel (OpenCV's default is ±3σ): the tails add nothing but time.
        sigma = constants.blur_sigma_px * scale
        size = 2 * int(np.ceil(2.0 * sigma)) + 1
        code = hue_codes(hsv, background_hue_deg, constants, belt)
        noise = _blurred_noise_variance(rectified, code, background_hue_deg, constants, size, sigma)
        stacked = cv2.cvtColor(image, cv2.COLOR_BGR2BGRA)  # 10× faster than np.dstack
        stacked[..., 3] = weight
        if outside is not None:
            stacked[..., 3][outside] = 0
        # Kept in uint8 (a quarter of float32's memory: the samples stay in cache).
        blurred = cv2.GaussianBlur(stacked, (size, size), sigma)
        if outside is not None:
            code[outside] = OUTSIDE
        return cls(code=code.ravel(), blurred=blurred, width=w, height=h,
                   edge_distance=_edge_distance(code, background_hue_deg, constants, scale), belt_value=belt,
                   noise_variance=noise)


def _blurred_noise_variance(image: np.ndarray, code: np.ndarray, background_hue_deg: float,
                            constants: FitnessConstants, size: int, sigma: float) -> np.ndarray:
    """Per channel, the variance (DN²) of the sensor noise that survives the
    refinement's blur: Immerkær's estimator (J. Immerkær, "Fast noise variance
    estimation", CVIU 1996: the mean |Laplacian difference| · sqrt(π/2) / 6)
    over the belt's pixels (plain, so texture adds little), times Σ g² of the
    blur kernel.  It falls with the light much more slowly than the signal."""
    hue = np.arange(180, dtype=np.float32) * 2.0
    belt_table = np.append(circular_difference_deg(hue, background_hue_deg) <= constants.outer_hue_tolerance_deg,
                           [False, False]).astype(np.uint8)
    on_belt = cv2.erode(belt_table[code], np.ones((3, 3), np.uint8))
    if cv2.countNonZero(on_belt) < 64:
        return np.zeros(3)
    laplacian = np.array([[1, -2, 1], [-2, 4, -2], [1, -2, 1]], np.float32)
    response = cv2.absdiff(cv2.filter2D(image, cv2.CV_32F, laplacian), 0.0)
    sigma_raw = np.sqrt(np.pi / 2.0) / 6.0 * np.array(cv2.mean(response, mask=on_belt)[:3])
    g = cv2.getGaussianKernel(size, sigma).ravel()
    # ×2: what the glint opening and the uint8 blur leave of white noise,
    # measured against noiseless renders (sim_backends/scene); + 1/12 DN²:
    # the rounding of ``blurred`` to uint8.
    return (2.0 * sigma_raw**2 * float(np.sum(g**2)) ** 2 + 1.0 / 12.0).astype(np.float64)


def _edge_distance(code: np.ndarray, background_hue_deg: float, constants: FitnessConstants,
                   scale: float = 1.0) -> np.ndarray:
    """Distance (working px, capped at ``outline_truncation_px`` · scale) to the boundary between
    belt (Eq. 7's "background" hue) and everything else: where the item's
    outline should lie.  Its opening drops the belt's noise specks."""
    hue = np.arange(180, dtype=np.float32) * 2.0
    belt_code = np.append(circular_difference_deg(hue, background_hue_deg) <= constants.outer_hue_tolerance_deg,
                          [False, True])  # ACHROMATIC, OUTSIDE (no boundary at the sensor's edge)
    not_belt = (~belt_code[code]).astype(np.uint8)
    square = np.ones((3, 3), np.uint8)
    not_belt = cv2.morphologyEx(not_belt, cv2.MORPH_OPEN, square)
    edge = not_belt ^ cv2.erode(not_belt, square)
    distance = cv2.distanceTransform(1 - edge, cv2.DIST_L2, 3)
    return np.minimum(distance, np.float32(constants.outline_truncation_px * scale))[..., None]


def resample_outline(outline_mm: np.ndarray, step_mm: float) -> np.ndarray:
    """Points every ``step_mm`` along a closed outline (K, 3) → (L, 3) float32.

    >>> square = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0]], float)
    >>> resample_outline(square, 5.0).shape
    (8, 3)
    """
    closed = np.vstack([outline_mm, outline_mm[:1]]).astype(np.float64)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed[:, :2], axis=0), axis=1))])
    if arc[-1] <= 0:
        return closed[:1].astype(np.float32)
    t = np.arange(0.0, arc[-1] - 1e-9, step_mm)
    return np.column_stack([np.interp(t, arc, closed[:, 0]), np.interp(t, arc, closed[:, 1]),
                            np.zeros_like(t)]).astype(np.float32)


class StereoScorer:
    """Scores many poses at once against one stereo pair for one photo model.

    :attr:`cameras` are the hand cameras as calibrated (full resolution,
    distorted: :meth:`project` and drawings use them); poses are scored on
    the images rectified by :class:`~cellctl.vision.rectify.Rectifier` at
    ``constants.image_scale``, through its distortion-free working cameras."""

    def __init__(
        self,
        model: PhotoModel,
        left: PinholeCamera,
        right: PinholeCamera,
        constants: FitnessConstants | None = None,
        inner: DotSet | None = None,
        outer: DotSet | None = None,
    ) -> None:
        self.model = model
        self.cameras = (left, right)
        self.T_cam_hand = tuple(np.linalg.inv(c.T_hand_cam) for c in self.cameras)
        self.constants = constants or FitnessConstants()
        self.rectifiers = tuple(Rectifier(c, self.constants.image_scale) for c in self.cameras)
        self.scale = self.rectifiers[0].scale
        self.working_cameras = tuple(r.camera for r in self.rectifiers)
        self._intrinsics = tuple(np.array([c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]]) for c in self.working_cameras)
        inner_table, self.outer_table = vote_tables(model.background_hue_deg, self.constants)
        self.inner_table = inner_table.ravel()
        self.outline = resample_outline(model.outline_mm, self.constants.outline_step_mm)
        self._set_dots(inner if inner is not None else model.inner, outer if outer is not None else model.outer)

    def _set_dots(self, inner: DotSet, outer: DotSet) -> None:
        self.inner, self.outer = inner, outer
        dot_class = np.where(
            self.inner.chromatic, np.clip(np.rint(self.inner.hue_deg / 2.0), 0, 179) % 180, ACHROMATIC
        ).astype(np.int32)
        self.inner_offset = dot_class * N_CODES
        self.points = np.vstack([self.inner.position_mm, self.outer.position_mm]).astype(np.float32)
        self.n_inner = len(self.inner)
        colours = np.vstack([self.inner.bgr, self.outer.bgr]).astype(np.float32)
        self.colours_centred = colours - colours.mean(axis=0)
        self.colours_squared = self.colours_centred**2
        self.colours_norm = np.sqrt(self.colours_squared.sum(axis=0)) + 1e-6
        self.max_fitness = self.constants.max_fitness(len(self.inner), len(self.outer))
        # An NCC over fewer dots (in weight) than this is no evidence of a match.
        self.min_weight = max(8.0, 0.05 * len(self.points))

    def with_dots(self, inner_index: np.ndarray, outer_index: np.ndarray) -> "StereoScorer":
        """The same scorer (cameras, rectification maps, tables) on a subset of the dots."""
        other = copy.copy(self)
        other._set_dots(self.inner.subset(inner_index), self.outer.subset(outer_index))
        return other

    def features(self, left: np.ndarray, right: np.ndarray) -> tuple[ImageFeatures, ImageFeatures]:
        """Rectify and preprocess one stereo pair (full-resolution BGR images as the cameras deliver them)."""
        return tuple(
            ImageFeatures.from_bgr(rectifier(image), self.model.background_hue_deg, self.constants,
                                   outside=rectifier.outside, scale=rectifier.scale)
            for rectifier, image in zip(self.rectifiers, (left, right))
        )

    def project(self, T_hand_model: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per camera: full-resolution pixels (M, N, 2) and visibility (M, N) of all dots (S_in then S_out)."""
        T = np.asarray(T_hand_model, dtype=np.float64)
        return [cam.project(self.points, np.matmul(Tch, T)) for cam, Tch in zip(self.cameras, self.T_cam_hand)]

    def _cam_poses(self, T_hand_model: np.ndarray):
        """Per camera: (T_cam_model (M, 4, 4) float64, working intrinsics (fx, fy, cx, cy), camera)."""
        T = np.asarray(T_hand_model, dtype=np.float64)
        if T.ndim == 2:
            T = T[None]
        return [(np.ascontiguousarray(np.matmul(Tch, T)), intrinsics, camera)
                for Tch, intrinsics, camera in zip(self.T_cam_hand, self._intrinsics, self.working_cameras)]

    def hue_fitness(
        self, T_hand_model: np.ndarray, features: tuple[ImageFeatures, ImageFeatures], details: bool = False
    ):
        """Eq. 5 for M poses → F (M,); with ``details`` also the per-camera
        fraction of S_in dots that match (Eq. 6 case A), shape (2, M)."""
        total = 0.0
        matched_fraction = []
        for (T, intrinsics, _), feat in zip(self._cam_poses(T_hand_model), features):
            # Eq. 6 over S_in, Eq. 7 over S_out; invisible dots vote 0.
            votes, matched = kernels.hue_votes(T, self.points, intrinsics, feat.width, feat.height, feat.code,
                                               self.inner_offset, self.inner_table, self.outer_table, self.n_inner,
                                               np.float32(self.constants.inner_match))
            total = total + votes
            matched_fraction.append(matched / max(self.n_inner, 1))
        fitness = total / 2.0  # Eq. 5
        if details:
            return fitness, np.array(matched_fraction)
        return fitness

    def photometric_score(self, T_hand_model: np.ndarray, features: tuple[ImageFeatures, ImageFeatures],
                          noise_corrected: bool = False) -> np.ndarray:
        """Mean over cameras and channels of the NCC between model and image colours → (M,) in [−1, 1].

        Dots outside an image are left out and dots on a glint weigh 0 (the
        4th channel of ``blurred``); a camera's NCC is multiplied by the
        fraction of dots it sees, so leaving the image is never rewarded.
        ``noise_corrected``: the image's sensor noise is taken off its colour
        variance (:func:`kernels.colour_ncc`), so the score of the right pose
        does not fall with the light."""
        zero = np.zeros(3)
        scores = [kernels.colour_ncc(T, self.points, intrinsics, feat.blurred, self.colours_centred, self.min_weight,
                                     feat.noise_variance if noise_corrected and feat.noise_variance is not None
                                     else zero)
                  for (T, intrinsics, _), feat in zip(self._cam_poses(T_hand_model), features)]
        return (scores[0] + scores[1]) / 2.0

    def outline_distance(self, T_hand_model: np.ndarray, features: tuple[ImageFeatures, ImageFeatures]) -> np.ndarray:
        """Chamfer term (M,): mean distance (full-resolution px, capped) from the projected model
        outline to the belt/not-belt boundary in each image, both cameras.

        The outlines are irregular (a soft cloth in a bag), so this tells a
        pose from its turn by 180° even where a plain print cannot.  Points
        outside an image count as capped."""
        cap = float(self.constants.outline_truncation_px * self.scale)
        total = 0.0
        for (T, intrinsics, _), feat in zip(self._cam_poses(T_hand_model), features):
            total = total + kernels.outline_chamfer(T, self.outline, intrinsics, feat.edge_distance[..., 0], cap)
        return total / (2.0 * self.scale)  # in full-resolution pixels
