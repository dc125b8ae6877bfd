"""One stereo pair → the pose of one photo-modelled item, and whether it is there.

Pipeline (``Recognizer.recognize``):

1. rectify each image at half size (one ``cv2.remap``: undistorted, so dots
   project by the pinhole model) and preprocess it once (hue codes, blurred
   colour, the belt/not-belt boundary's distance map, the sensor noise);
2. candidate regions: every non-belt blob of the left image paired with every
   one of the right, triangulated and ranked by how well their areas match the
   model's (:meth:`Recognizer.candidate_regions`).  Each is searched in turn,
   the most plausible first, until one holds this item: a neighbour larger
   than the item, or two items merged into one blob, cannot hide it;
3. per region, the GA over φ = (x, y, z, θ) (or 6-DOF with a quaternion) in a
   box around it, a quarter of the first generation seeded there, maximising
   Eq. 5 on a subsample of the dots — the paper's search;
4. refinement of (x, y, z, θ, scale) — plus the two tilts in the 6-DOF pose
   space — on the smooth photometric score with more dots
   (:mod:`cellctl.vision.refine`): the GA's answer and its best other starts
   coarsely on NCC − weight · outline chamfer, the winner against its own
   turn by 180° (judged mostly by the outline: an oblong, nearly symmetric
   print), the best one finely on the NCC;
5. the ``found`` decision on the final pose with *all* dots: F / F_max
   (Eq. 5 normalised by every dot voting its best), the fraction of S_in dots
   that match (Eq. 6 case A) in the *worse* of the two cameras, the
   photometric NCC corrected for the image's sensor noise, NCC + F/F_max, and
   the outline chamfer.  All must pass: an empty belt fails the first two,
   another item fails the NCC, the sum or the chamfer (see FoundCriterion).
   When nothing was found and the colours fit poorly, or the outline fits
   poorly, one more GA run over the whole box is made and the better fit kept.

``z_mm`` is the distance from Σ_H to the item's top surface (Σ_M's origin).
``stage_ms`` splits the recognition's CPU time by stage.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from cellctl.config.cameras import CamerasConfig
from cellctl.errors import InputError
from cellctl.vision.camera import PinholeCamera
from cellctl.vision.fitness import FitnessConstants, StereoScorer
from cellctl.vision.hue import circular_difference_deg
from cellctl.vision.photomodel import PhotoModel, check_image
from cellctl.vision.poses import pose4_to_matrix, pose6_to_matrix, wrap_deg
from cellctl.vision.refine import RefineSettings, refine, refine_many, scaled_matrices, start_candidates
from cellctl.vision.search.ga import PRESETS, GAConfig, GeneticSearch


class FoundCriterion(BaseModel):
    """Calibrated on rendered scenes (same cloth / another cloth / empty belt,
    100–1300 lx, fluorescent and LED): hue votes fall under a colour cast
    (LED) but the NCC stays; another cloth can reach F/F_max ≈ 0.6 (similar
    hues) or NCC ≈ 0.5 (an outline on the belt), never both."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    min_normalized_fitness: float = Field(0.2, description="F / F_max at the final pose")
    min_matched_fraction: float = Field(0.2, description="S_in dots matching in the worse camera")
    min_photometric_score: float = Field(0.45, description="NCC of model and image colours")
    min_combined: float = Field(1.05, description="NCC + F / F_max")
    max_outline_px: float = Field(
        3.0, gt=0, description="outline chamfer (true pairs ≤ 1.9 px, another cloth or the bare belt ≥ 4 px)"
    )


class RecognizerSettings(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    pose_space: str = Field("4dof", pattern="^(4dof|6dof)$")
    # The paper's GA; it stops once the best F gains less than 1 (half a
    # matching dot) in 5 generations: the refinement does the fine work.
    ga: GAConfig = PRESETS["paper"].model_copy(update={"tolerance": 1.0, "patience": 5, "max_generations": 40})
    # Search box around the nominal observation pose (0, 0, 685, θ); x and y
    # span 409.5 mm = 0.1 mm per bit with 12 bits (cloth paper §3.5).
    x_range_mm: tuple[float, float] = (-204.75, 204.75)
    y_range_mm: tuple[float, float] = (-204.75, 204.75)
    z_range_mm: tuple[float, float] = (535.0, 835.0)
    theta_range_deg: tuple[float, float] = (-180.0, 180.0)
    tilt_range: float = Field(0.05, gt=0, le=1, description="6-DOF: |ε1|, |ε2| bound (0.05 ≈ 5.7°)")
    seed_from_blob: bool = Field(
        True, description="search around each triangulated non-belt blob in turn, part of the GA seeded there"
    )
    seed_fraction: float = Field(0.25, ge=0, le=1)
    max_regions: int = Field(3, ge=1, description="candidate regions searched at most (the most plausible first)")
    region_gap_mm: float = Field(30.0, gt=0, description="the two blob centroid rays must pass this close")
    region_merge_mm: float = Field(20.0, gt=0, description="candidates closer than this in x, y are one")
    region_z_mm: float = Field(60.0, gt=0, description="± z of a region's search box around its triangulated point")
    region_margin_mm: float = Field(
        20.0, ge=0, description="± x, y of a region's search box: half the model's radius plus this"
    )
    retry_outline_px: float = Field(
        1.2, gt=0, description="one more GA run over the whole box when the best fit's NCC is below "
        "retry_photometric and its outline chamfer exceeds this (px; the right pose of a plain or striped print "
        "fits within ~0.8 px, a flip or a z/scale slip does not) or nothing was found"
    )
    retry_photometric: float = Field(0.85, le=1, description="see retry_outline_px (a chamfer over max_outline_px "
                                     "always retries)")
    # Dots per stage: at half size a 150 mm cloth is ~90 working px across,
    # so a few hundred dots already sample every working pixel of it.
    ga_inner: int = Field(100, ge=8)
    ga_outer: int = Field(60, ge=4)
    refine_inner: int = Field(150, ge=8, description="dots of the coarse multi-start refinement")
    refine_outer: int = Field(80, ge=4)
    final_inner: int = Field(300, ge=8, description="dots of the final refinement")
    final_outer: int = Field(150, ge=4)
    refine: RefineSettings = RefineSettings()
    fitness: FitnessConstants = FitnessConstants()
    found: FoundCriterion = FoundCriterion()


@dataclass
class Recognition:
    x_mm: float
    y_mm: float
    z_mm: float
    theta_deg: float
    fitness: float  # Eq. 5 with all dots at the final pose
    found: bool
    elapsed_ms: float
    generations: int
    normalized_fitness: float = 0.0
    matched_fraction: float = 0.0  # worse camera
    photometric_score: float = 0.0
    scale: float = 1.0
    thickness_mm: float | None = None  # implied by the scale, for the record
    ga_pose: list[float] = field(default_factory=list)
    ga_fitness: float = 0.0
    refine_iterations: int = 0
    outline_distance_px: float = 0.0  # chamfer of the projected outline to the image boundary, both cameras
    attempts: int = 1  # GA runs: one per candidate region tried, one more when every fit was poor
    # CPU ms of the calling thread per stage (preprocess, regions, ga, refine,
    # decide): unlike elapsed_ms (wall) it does not grow while a shared core waits.
    stage_ms: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        out = asdict(self)
        for key, value in out.items():
            if isinstance(value, float):
                out[key] = round(value, 4)
        out["ga_pose"] = [round(v, 3) for v in self.ga_pose]
        out["stage_ms"] = {key: round(value, 2) for key, value in self.stage_ms.items()}
        return out


_cpu = time.thread_time  # per-stage clock: CPU time of this thread


def _stride_subset(n: int, count: int) -> np.ndarray:
    """About ``count`` indices spread evenly over 0..n−1 (dots are in grid order)."""
    if n <= count:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, count).round().astype(int))


class Recognizer:
    """Recognise one photo model in stereo pairs; build once, call ``recognize`` per pair."""

    def __init__(self, cameras: CamerasConfig, model: PhotoModel, settings: RecognizerSettings | None = None) -> None:
        self.settings = settings or RecognizerSettings()
        self.model = model
        self.left = PinholeCamera.from_config(cameras.left)
        self.right = PinholeCamera.from_config(cameras.right)
        s = self.settings
        self.scorer = StereoScorer(model, self.left, self.right, s.fitness)
        # The same scorer (rectification maps, vote tables) on fewer dots per stage.
        self.ga_scorer, self.refine_scorer, self.final_scorer = (
            self.scorer.with_dots(_stride_subset(len(model.inner), n_in), _stride_subset(len(model.outer), n_out))
            for n_in, n_out in ((s.ga_inner, s.ga_outer), (s.refine_inner, s.refine_outer),
                                (s.final_inner, s.final_outer))
        )
        if s.pose_space == "4dof":
            lower = [s.x_range_mm[0], s.y_range_mm[0], s.z_range_mm[0], s.theta_range_deg[0]]
            upper = [s.x_range_mm[1], s.y_range_mm[1], s.z_range_mm[1], s.theta_range_deg[1]]
            self._to_matrix = pose4_to_matrix
        else:
            lower = [s.x_range_mm[0], s.y_range_mm[0], s.z_range_mm[0], -s.tilt_range, -s.tilt_range, -1.0]
            upper = [s.x_range_mm[1], s.y_range_mm[1], s.z_range_mm[1], s.tilt_range, s.tilt_range, 1.0]
            self._to_matrix = pose6_to_matrix
        self.search = GeneticSearch(lower, upper, s.ga)
        # A blob's centroid lies within about half the item's radius of Σ_M's
        # origin (part of it out of view, a neighbour merged into it).
        radius = float(np.max(np.hypot(model.outline_mm[:, 0], model.outline_mm[:, 1])))
        self._region_reach_mm = 0.5 * radius + s.region_margin_mm
        hue = np.arange(180, dtype=np.float32) * 2.0
        near_belt = circular_difference_deg(hue, model.background_hue_deg) <= s.fitness.outer_hue_tolerance_deg
        # Code → "belt" (Eq. 7's background); achromatic is not belt, off the sensor counts as belt.
        self._belt_code = np.concatenate([near_belt, [False, True]])
        self._expected_sizes = (self.left.image_size, self.right.image_size)

    def _check(self, image: np.ndarray, name: str, size: tuple[int, int]) -> np.ndarray:
        image = check_image(image, name)
        if (image.shape[1], image.shape[0]) != tuple(size):
            raise InputError(
                f"{name} image is {image.shape[1]}x{image.shape[0]} but cameras.yaml says {size[0]}x{size[1]}"
            )
        return image

    def _ga_pose_to_4dof(self, best: np.ndarray) -> np.ndarray:
        if len(best) == 4:
            return best.copy()
        T = self._to_matrix(best[None])[0]
        theta = np.degrees(np.arctan2(T[1, 0], T[0, 0]))
        return np.array([best[0], best[1], best[2], theta])

    def candidate_regions(self, features) -> list[np.ndarray]:
        """Hand-frame points of the items in view, the most plausible first (at most ``max_regions``).

        Every non-belt blob of the left image is paired with every one of the
        right image; a pair whose centroid rays pass within ``region_gap_mm``
        at a z inside the search box is a candidate.  Candidates are ranked by
        how well both blobs' areas match the model's area seen at that z
        (|log ratio|, summed over the cameras): a neighbour of another size, a
        sliver of one at the edge or two items merged into one blob rank
        behind the item itself.  The search then tries each in turn."""
        s = self.settings
        belt_code = self._belt_code
        blobs = []
        for camera, feat in zip(self.scorer.working_cameras, features):
            code = feat.code.reshape(feat.height, feat.width)[::2, ::2]
            # Noise and the belt's streaks give scattered pixels (the opening drops them).
            mask = cv2.morphologyEx((~belt_code[code]).astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
            count, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
            K_inverse = np.linalg.inv(camera.K)
            R, t = camera.T_hand_cam[:3, :3], camera.T_hand_cam[:3, 3]
            found = []
            for label in range(1, count):
                area = stats[label, cv2.CC_STAT_AREA]
                if area < 0.005 * mask.size:
                    continue
                direction = R @ (K_inverse @ np.array([*(2.0 * centroids[label]), 1.0]))
                found.append((t, direction / np.linalg.norm(direction), 4.0 * float(area), camera.K[0, 0] * camera.K[1, 1]))
            blobs.append(found)
        low, high = s.z_range_mm
        ranked = []
        for p1, d1, area1, f1 in blobs[0]:
            for p2, d2, area2, f2 in blobs[1]:
                # Closest points of two lines: solve for a, b in p1 + a d1 ≈ p2 + b d2.
                A = np.array([[d1 @ d1, -d1 @ d2], [d1 @ d2, -d2 @ d2]])
                if abs(np.linalg.det(A)) < 1e-12:
                    continue
                a_, b_ = np.linalg.solve(A, np.array([(p2 - p1) @ d1, (p2 - p1) @ d2]))
                q1, q2 = p1 + a_ * d1, p2 + b_ * d2
                point = (q1 + q2) / 2.0
                if not (np.all(np.isfinite(point)) and low <= point[2] <= high
                        and np.linalg.norm(q1 - q2) <= s.region_gap_mm):
                    continue
                expected = self.model.area_mm2 / point[2] ** 2
                mismatch = abs(np.log(area1 / (f1 * expected))) + abs(np.log(area2 / (f2 * expected)))
                ranked.append((mismatch, point))
        ranked.sort(key=lambda entry: entry[0])
        points: list[np.ndarray] = []
        for _, point in ranked:
            if all(np.linalg.norm(point[:2] - other[:2]) > s.region_merge_mm for other in points):
                points.append(point)
            if len(points) >= s.max_regions:
                break
        return points

    def _search_box(self, centre: np.ndarray | None) -> GeneticSearch:
        """The GA over the whole box, or over the part of it around one candidate region."""
        if centre is None:
            return self.search
        s = self.settings
        lower, upper = self.search.lower.copy(), self.search.upper.copy()
        reach = np.array([self._region_reach_mm, self._region_reach_mm, s.region_z_mm])
        lower[:3] = np.maximum(lower[:3], np.minimum(centre - reach, upper[:3] - 2 * reach))
        upper[:3] = np.minimum(upper[:3], np.maximum(centre + reach, lower[:3] + 2 * reach))
        return GeneticSearch(lower, upper, s.ga)

    def _seeds(self, points: list[np.ndarray], rng: np.random.Generator) -> np.ndarray | None:
        """First-generation individuals at the candidate regions, θ spread over the circle."""
        count = int(round(self.settings.seed_fraction * self.settings.ga.population))
        if not points or count <= 0:
            return None
        per = max(1, count // len(points))
        rows = []
        for point in points:
            thetas = wrap_deg(np.linspace(-180.0, 180.0, per, endpoint=False) + rng.uniform(0, 360.0 / per))
            if self.settings.pose_space == "4dof":
                rows.append(np.column_stack([np.full((per, 3), point), thetas]))
            else:  # untilted: quaternion (cos θ/2, 0, 0, sin θ/2), ε0 ≥ 0 for |θ| ≤ 180°
                half = np.radians(thetas) / 2.0
                rows.append(np.column_stack([np.full((per, 3), point), np.zeros((per, 2)), np.sin(half)]))
        return np.vstack(rows)

    def _search(self, features, rng: np.random.Generator, search: GeneticSearch, initial: np.ndarray | None,
                clock: dict):
        """GA, then refinement: (pose, scale, refinement iterations, GA result, outline chamfer px, NCC)."""
        to_matrix = self._to_matrix
        began = _cpu()
        ga = search.run(lambda p: self.ga_scorer.hue_fitness(to_matrix(p), features), rng, initial=initial)
        clock["ga"] += _cpu() - began
        began = _cpu()
        pose = self._ga_pose_to_4dof(ga.best)
        pose[3] = wrap_deg(pose[3])
        scale, iterations, tilt = 1.0, 0, None
        rs = self.settings.refine
        six_dof = self.settings.pose_space == "6dof"  # the refinement follows the pose space
        if rs.enabled:
            starts = start_candidates(
                np.array([self._ga_pose_to_4dof(p) for p in ga.population]), ga.fitness
            )
            starts[0] = pose
            first = self.refine_scorer.photometric_score(pose4_to_matrix(starts), features)
            # The GA's own answer is always refined; another start (a turn by
            # 90/180/270° or another GA individual) replaces it when its
            # refined score (NCC − weight · outline chamfer) is better.
            others = 1 + np.argsort(-first[1:], kind="stable")[: max(rs.candidates - 1, 0)]
            # (Coarse refinement on the GA's sparse dots is faster but drifts on fine prints.)
            chosen = starts[[0, *others]]
            coarse = refine_many(self.refine_scorer, features, chosen, rs, final_step=rs.coarse_step,
                                 max_iterations=rs.coarse_max_iterations, prune_margin=rs.prune_margin,
                                 outline_weight=rs.outline_weight,
                                 start_tilts=np.zeros((len(chosen), 2)) if six_dof else None)
            # Scores are NCC − weight · chamfer: on a plain print the NCC of a
            # turn by 180° is almost the same, the irregular outline's chamfer is not.
            winner = coarse[0]
            for candidate in coarse[1:]:
                if candidate.score > winner.score + rs.switch_margin:
                    winner = candidate
            # The winner's own turn by 180°, refined from where the winner ended:
            # a start that was pruned a few degrees off the right basin, while
            # its turn converged, must not leave the flip unchallenged (an
            # oblong, nearly symmetric print and outline).
            # Both from where the winner ended, with the same steps, so that neither is further along.
            both = np.vstack([winner.pose, winner.pose + np.array([0.0, 0.0, 0.0, 180.0])])
            pair = refine_many(self.refine_scorer, features, both, rs, start_scales=np.full(2, winner.scale),
                               z_references=np.full(2, winner.pose[2]), initial_step=rs.coarse_step,
                               final_step=rs.coarse_step, max_iterations=rs.coarse_max_iterations,
                               outline_weight=rs.outline_weight,
                               start_tilts=None if winner.tilt_deg is None else np.tile(winner.tilt_deg, (2, 1)))
            # Judged mostly by the outline: on a plain or striped print the NCC
            # of a flip can come out higher, its chamfer does not.
            T_pair = np.vstack([self._matrix(c.pose, c.scale, c.tilt_deg) for c in pair])
            merit = (self.final_scorer.photometric_score(T_pair, features)
                     - rs.flip_outline_weight * self.scorer.outline_distance(T_pair, features))
            winner = pair[1] if merit[1] > merit[0] + rs.switch_margin else pair[0]
            coarse += pair
            result = refine(
                self.final_scorer, features, winner.pose, rs, start_scale=winner.scale,
                initial_step=rs.coarse_step, outline_weight=rs.final_outline_weight,
                start_tilt=winner.tilt_deg, stage=1,
            )
            iterations = result.iterations + sum(r.iterations for r in coarse)
            outline = float(self.scorer.outline_distance(self._matrix(result.pose, result.scale, result.tilt_deg),
                                                         features)[0])
            if outline > rs.restart_outline_px:
                # The steps shrank before the z/scale valley was crossed (the
                # outline shows it): once more from there with the coarse steps.
                again = refine(
                    self.final_scorer, features, result.pose, rs, start_scale=result.scale,
                    initial_step=rs.coarse_step, outline_weight=rs.final_outline_weight,
                    start_tilt=result.tilt_deg, stage=1,
                )
                iterations += again.iterations
                if again.score > result.score:
                    result = again
            pose, scale, tilt = result.pose, result.scale, result.tilt_deg
        T = self._matrix(pose, scale, tilt)
        fit = (pose, scale, iterations, ga, float(self.scorer.outline_distance(T, features)[0]),
               float(self.final_scorer.photometric_score(T, features)[0]), tilt)
        clock["refine"] += _cpu() - began
        return fit

    @staticmethod
    def _matrix(pose: np.ndarray, scale: float, tilt: np.ndarray | None) -> np.ndarray:
        """T_H_M (1, 4, 4) of a refined pose (x, y, z, θ), model scale and, in 6-DOF, tilts."""
        variables = [*pose, scale] + ([] if tilt is None else list(tilt))
        return scaled_matrices(np.array([variables]), np.array([pose[2]]))[0]

    def _decide(self, features, fit: tuple, clock: dict) -> dict:
        """The found decision at a final pose with all dots (see FoundCriterion)."""
        began = _cpu()
        pose, scale, outline_px, tilt = fit[0], fit[1], fit[4], fit[6]
        T = self._matrix(pose, scale, tilt)
        fitness, matched = self.scorer.hue_fitness(T, features, details=True)
        # Noise-corrected (the sensor noise of a dim image lowers the NCC of the right pose).
        photometric = float(self.scorer.photometric_score(T, features, noise_corrected=True)[0])
        normalized = float(fitness[0]) / self.scorer.max_fitness
        worse_matched = float(matched[:, 0].min())
        crit = self.settings.found
        found = (
            normalized >= crit.min_normalized_fitness
            and worse_matched >= crit.min_matched_fraction
            and photometric >= crit.min_photometric_score
            and photometric + normalized >= crit.min_combined
            and outline_px <= crit.max_outline_px
        )
        clock["decide"] += _cpu() - began
        return {"found": bool(found), "fitness": float(fitness[0]), "normalized": normalized,
                "matched": worse_matched, "photometric": photometric}

    def recognize(self, left_bgr: np.ndarray, right_bgr: np.ndarray, seed: int = 0) -> Recognition:
        left_bgr = self._check(left_bgr, "left", self._expected_sizes[0])
        right_bgr = self._check(right_bgr, "right", self._expected_sizes[1])
        start = time.perf_counter()
        clock = dict.fromkeys(("preprocess", "regions", "ga", "refine", "decide"), 0.0)
        began = _cpu()
        features = self.scorer.features(left_bgr, right_bgr)
        s, rs = self.settings, self.settings.refine
        clock["preprocess"] = _cpu() - began
        began = _cpu()
        regions = self.candidate_regions(features) if s.seed_from_blob else []
        clock["regions"] = _cpu() - began
        # Every candidate region in turn (the most plausible first) until one
        # holds this item; the whole box when there is none.
        plan = [(point, self._search_box(point)) for point in regions] or [(None, self.search)]
        best, attempts, iterations = None, 0, 0
        for point, search in plan:
            rng = np.random.default_rng([seed, attempts])
            initial = None if point is None else self._seeds([point], rng)
            fit = self._search(features, rng, search, initial, clock)
            verdict = self._decide(features, fit, clock)
            attempts += 1
            iterations += fit[2]
            merit = fit[5] - rs.final_outline_weight * fit[4]
            if best is None or verdict["found"] > best[1]["found"] or (
                    verdict["found"] == best[1]["found"] and merit > best[2]):
                best = (fit, verdict, merit)
            if verdict["found"]:
                break
        fit, verdict, _ = best
        poor_colours = fit[5] < s.retry_photometric
        if rs.enabled and (fit[4] > s.found.max_outline_px
                           or (poor_colours and (fit[4] > s.retry_outline_px or not verdict["found"]))):
            # The outline or the colours do not fit well: the GA may have ended
            # in a wrong basin (a dark 100 lx scene, now and then; a square
            # cloth turned by 90°), or the item is not there.  One more
            # independent run over the whole box, seeded at every region; the
            # better fit (NCC − weight · chamfer) wins.
            rng = np.random.default_rng([seed, attempts])
            second = self._search(features, rng, self.search, self._seeds(regions, rng), clock)
            second_verdict = self._decide(features, second, clock)
            attempts += 1
            iterations += second[2]
            merit = second[5] - rs.final_outline_weight * second[4]
            if (second_verdict["found"], merit) > (verdict["found"], best[2]):
                fit, verdict = second, second_verdict
        pose, scale, _, ga, outline_px, _, tilt = fit
        if tilt is not None:  # θ: Σ_M's x axis projected on Σ_H's xy plane (vision contract)
            R = self._matrix(pose, 1.0, tilt)[0]
            pose = np.array([*pose[:3], np.degrees(np.arctan2(R[1, 0], R[0, 0]))])
        elapsed_ms = (time.perf_counter() - start) * 1000.0
        # s = (D − t) / (D − t_nominal): the thickness the scale implies.
        D = self.model.belt_distance_mm
        thickness = D - scale * (D - self.model.nominal_thickness_mm)
        return Recognition(
            x_mm=float(pose[0]), y_mm=float(pose[1]), z_mm=float(pose[2]), theta_deg=float(wrap_deg(pose[3])),
            fitness=verdict["fitness"], found=verdict["found"], elapsed_ms=elapsed_ms, generations=ga.generations,
            normalized_fitness=verdict["normalized"], matched_fraction=verdict["matched"],
            photometric_score=verdict["photometric"], scale=scale, thickness_mm=float(thickness),
            ga_pose=[float(v) for v in ga.best], ga_fitness=float(ga.best_fitness), refine_iterations=iterations,
            outline_distance_px=outline_px, attempts=attempts,
            stage_ms={key: value * 1000.0 for key, value in clock.items()},
        )
