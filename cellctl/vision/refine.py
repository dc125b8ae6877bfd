"""Local refinement after the GA (the hue fitness is flat near its peak).

Why: Eqs. 6–7 vote per pixel with integer lookups, so F is a staircase, and
flattest in z; worse, the model's mm/px scale is only known up to the item's
unknown thickness (≤ 5 %), and a fixed-scale model matches that error with a
z error (z·Δs ≈ 685 mm × 2 % ≈ 14 mm).  The stereo pair separates the two: the
image *size* depends on s/z, the *disparity* between left and right on z alone.

So we search five variables around the GA's answer: x, y, z, θ and the
apparent scale k, with the model scaled by s = k · z / z_GA about Σ_M's origin
(so changing z at fixed k moves only the disparity, not the size: a round
valley instead of a diagonal one).  The score is the smooth photometric NCC of
:meth:`~cellctl.vision.fitness.StereoScorer.photometric_score` (bilinear
sub-pixel sampling of blurred images).  The optimiser is a vectorised pattern
search: all ±step neighbours of the current point are scored in one call; move
to the best, halve the steps when none improves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cellctl.vision.fitness import ImageFeatures, StereoScorer
from cellctl.vision.poses import pose4_to_matrix, wrap_deg


class RefineSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    enabled: bool = True
    initial_step: tuple[float, float, float, float, float] = Field(
        (3.0, 3.0, 10.0, 3.0, 0.02), description="x mm, y mm, z mm, θ deg, apparent scale k"
    )
    final_step: tuple[float, float, float, float, float] = (0.2, 0.2, 0.6, 0.2, 0.001)
    max_iterations: int = Field(40, ge=1)
    candidates: int = Field(3, ge=1, description="starts refined coarsely (the GA's best among them)")
    switch_margin: float = Field(0.0, ge=0, description="another start must beat the GA's by this much (NCC − weight · chamfer)")
    outline_weight: float = Field(
        0.2, ge=0, description="per px of chamfer distance, against the NCC, in the coarse refinement of the starts"
    )
    final_outline_weight: float = Field(0.2, ge=0, description="... and in the final refinement")
    coarse_step: tuple[float, float, float, float, float] = (1.0, 1.0, 3.0, 1.0, 0.008)
    coarse_max_iterations: int = Field(12, ge=1)
    prune_margin: float = Field(0.08, ge=0, description="coarse starts this far behind the best are dropped")
    scale_limits: tuple[float, float] = Field((0.9, 1.1), description="allowed model scale s (thickness ±5 % and more)")
    flip_outline_weight: float = Field(
        1.0, ge=0, description="per px of chamfer, against the NCC, when the winner is compared with its turn by 180°"
    )
    restart_outline_px: float = Field(
        1.0, gt=0, description="the final refinement starts once more when its outline chamfer exceeds this (px)"
    )
    tilt_steps_deg: tuple[float, float, float] = Field(
        (1.0, 0.5, 0.1), description="6-DOF pose space: initial, coarse and final steps of the two tilts"
    )
    tilt_limit_deg: float = Field(6.0, gt=0, description="6-DOF: |tilt| about x_H and y_H at most")


@dataclass
class RefineResult:
    pose: np.ndarray  # (x, y, z, θ)
    scale: float  # s: true size / nominal-thickness model size
    score: float
    iterations: int
    tilt_deg: np.ndarray | None = None  # (about x_H, about y_H) in the 6-DOF pose space


def tilt_rotations(tilt_deg: np.ndarray) -> np.ndarray:
    """(M, 2) tilts (about x_H, then about y_H, degrees) → (M, 3, 3) Rot_x · Rot_y."""
    a, b = np.radians(tilt_deg[:, 0]), np.radians(tilt_deg[:, 1])
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    R = np.zeros((len(tilt_deg), 3, 3))
    R[:, 0, 0], R[:, 0, 2] = cb, sb
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sa * sb, ca, -sa * cb
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -ca * sb, sa, ca * cb
    return R


def scaled_matrices(variables: np.ndarray, z_reference: float) -> tuple[np.ndarray, np.ndarray]:
    """(M, 5) (x, y, z, θ, k) or (M, 7) (…, tilt about x_H, about y_H in degrees) →
    T_H_M = Trans(x, y, z) · Rot_x · Rot_y · Rot_z(θ) with the model scaled by
    s = k·z/z_ref, and s."""
    variables = np.atleast_2d(variables)
    scale = variables[:, 4] * variables[:, 2] / z_reference
    T = pose4_to_matrix(variables[:, :4])
    if variables.shape[1] >= 7:
        T[:, :3, :3] = np.matmul(tilt_rotations(variables[:, 5:7]), T[:, :3, :3])
    T[:, :3, :3] *= scale[:, None, None]
    return T, scale


def refine_many(
    scorer: StereoScorer,
    features: tuple[ImageFeatures, ImageFeatures],
    poses: np.ndarray,
    settings: RefineSettings | None = None,
    *,
    start_scales: np.ndarray | None = None,
    z_references: np.ndarray | None = None,
    initial_step=None,
    final_step=None,
    max_iterations: int | None = None,
    prune_margin: float | None = None,
    outline_weight: float = 0.0,
    start_tilts: np.ndarray | None = None,
    stage: int = 0,
) -> list[RefineResult]:
    """Refine K starts (K, 4) at once: every iteration scores all starts'
    neighbours in ONE call (the cost is per call far more than per pose).

    Per start, an iteration scores the centre and its ±step neighbours on the
    five axes; the best of them becomes the new best.  When the centre itself
    is best, the per-axis parabolas through f(−h), f(0), f(+h) propose the
    next centre (their vertex, within ±h), which the next iteration scores
    with its own neighbours; when nothing improves, the steps halve.

    With ``outline_weight`` > 0 the score is NCC − weight × the chamfer term
    (:meth:`StereoScorer.outline_distance`, px): the starts then stay in the
    basin their outline fits, and their scores compare turns fairly.
    """
    settings = settings or RefineSettings()
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    k_count = len(poses)
    z_ref = poses[:, 2].copy() if z_references is None else np.asarray(z_references, dtype=float)
    scales = np.ones(k_count) if start_scales is None else np.asarray(start_scales, dtype=float)
    best_x = np.column_stack([poses, scales * z_ref / poses[:, 2]])
    step0 = np.array(settings.initial_step if initial_step is None else initial_step, dtype=float)
    final = np.array(settings.final_step if final_step is None else final_step, dtype=float)
    if start_tilts is not None:
        # 6-DOF: two more variables, the tilts about x_H and y_H (stage 0 from the
        # initial tilt step, stage 1 from the coarse one).
        best_x = np.column_stack([best_x, np.asarray(start_tilts, dtype=float).reshape(k_count, 2)])
        tilt = settings.tilt_steps_deg
        step0 = np.append(step0, [tilt[stage]] * 2)
        final = np.append(final, [tilt[1] if final_step is not None and stage == 0 else tilt[2]] * 2)
    dims = best_x.shape[1]
    best_f = np.full(k_count, -np.inf)
    centre = best_x.copy()
    step = np.tile(step0, (k_count, 1))
    low_s, high_s = settings.scale_limits
    offsets = np.vstack([np.zeros(dims), np.eye(dims), -np.eye(dims)])  # (2D + 1, D)
    n_probe = len(offsets)
    iterations = np.zeros(k_count, dtype=int)
    active = np.ones(k_count, dtype=bool)
    for iteration in range(settings.max_iterations if max_iterations is None else max_iterations):
        if prune_margin is not None and iteration >= 3:
            # A start far behind the leader after three rounds will not catch up.
            active &= best_f >= best_f.max() - prune_margin
        rows = np.flatnonzero(active)
        if rows.size == 0:
            break
        batch = centre[rows, None, :] + offsets[None] * step[rows, None, :]  # (A, 2D + 1, D)
        flat = batch.reshape(-1, dims)
        T, s = scaled_matrices(flat, np.repeat(z_ref[rows], n_probe))
        score = scorer.photometric_score(T, features)
        if outline_weight > 0:
            score = score - outline_weight * scorer.outline_distance(T, features)
        allowed = (s >= low_s) & (s <= high_s)
        if dims > 5:
            allowed &= np.all(np.abs(flat[:, 5:7]) <= settings.tilt_limit_deg, axis=1)
        values = np.where(allowed, score, -np.inf)
        values = values.reshape(len(rows), n_probe)
        for a, k in enumerate(rows):
            iterations[k] += 1
            f = values[a]
            j = int(np.argmax(f))
            if f[j] > best_f[k]:
                best_f[k], best_x[k] = f[j], batch[a, j]
                if j == 0:
                    # The centre is best: parabola vertex per axis, within ±h.
                    plus, minus = f[1:dims + 1], f[dims + 1:]
                    curvature = plus + minus - 2.0 * f[0]
                    ok = np.isfinite(plus) & np.isfinite(minus) & (curvature < 0)
                    vertex = np.zeros(dims)
                    vertex[ok] = 0.5 * (minus[ok] - plus[ok]) / curvature[ok]
                    vertex = np.clip(vertex, -1.0, 1.0) * step[k]
                    centre[k] = best_x[k] + vertex
                    # Near the optimum the steps shrink to the parabola's reach.
                    step[k] = np.maximum(np.minimum(step[k], 2.0 * np.abs(vertex)), step[k] / 4.0)
                else:
                    centre[k] = best_x[k]
            else:
                centre[k] = best_x[k]
                step[k] = step[k] / 2.0
            if np.all(step[k] <= final):
                active[k] = False
    results = []
    for k in range(k_count):
        x = best_x[k]
        out = x[:4].copy()
        out[3] = wrap_deg(out[3])
        results.append(RefineResult(pose=out, scale=float(x[4] * x[2] / z_ref[k]), score=float(best_f[k]),
                                    iterations=int(iterations[k]), tilt_deg=x[5:7].copy() if dims > 5 else None))
    return results


def refine(
    scorer: StereoScorer,
    features: tuple[ImageFeatures, ImageFeatures],
    pose: np.ndarray,
    settings: RefineSettings | None = None,
    *,
    start_scale: float = 1.0,
    z_reference: float | None = None,
    initial_step=None,
    final_step=None,
    outline_weight: float = 0.0,
    start_tilt: np.ndarray | None = None,
    stage: int = 0,
) -> RefineResult:
    """Refine one start (see :func:`refine_many`)."""
    return refine_many(
        scorer, features, np.asarray(pose, dtype=float)[None], settings, start_scales=np.array([start_scale]),
        z_references=None if z_reference is None else np.array([z_reference]),
        initial_step=initial_step, final_step=final_step, outline_weight=outline_weight,
        start_tilts=None if start_tilt is None else np.asarray(start_tilt, dtype=float)[None], stage=stage,
    )[0]


def start_candidates(ga_population: np.ndarray, ga_fitness: np.ndarray, count: int = 6) -> np.ndarray:
    """Distinct starts for the refinement, (K, 4): the GA's best, its turns by
    90°, 180° and 270° (a near-symmetric print or outline fools the hue votes
    there), and the best other individuals more than 15 mm or 15° away."""
    best = ga_population[0]
    starts = [best] + [best + [0, 0, 0, turn] for turn in (90.0, 180.0, 270.0)]
    for pose in ga_population[1:][np.argsort(-ga_fitness[1:], kind="stable")]:
        if len(starts) >= 4 + count:
            break
        far = all(
            np.hypot(*(pose[:2] - s[:2])) > 15.0 or abs(wrap_deg(pose[3] - s[3])) > 15.0 for s in starts
        )
        if far:
            starts.append(pose)
    out = np.array(starts, dtype=float)
    out[:, 3] = wrap_deg(out[:, 3])
    return out
