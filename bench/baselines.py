"""Baselines for the recognition accuracy bench (``bench/recognition_accuracy.py``).

(c) :class:`CMASearch` — CMA-ES (the ``cma`` package) maximising the *same*
    fitness as the paper's GA (Eq. 5 on the GA's dot subset, same search box);
    the ``found`` decision is the recognizer's own criterion at the CMA pose.
(d) :class:`FeatureBaseline` — SIFT (or, with ``detector="orb"``, ORB and
    Hamming matching: the plain OpenCV feature pipeline the speed bench
    times) keypoints of the model photo (the template, its metric scale from
    the model camera at the nominal thickness), matched in each hand image
    (ratio test), RANSAC PnP per camera, the two poses fused by inlier count.

Both return :class:`Estimate`.  Not production code: bench only.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cma
import cv2
import numpy as np

from cellctl.vision.camera import PinholeCamera
from cellctl.vision.photomodel import PhotoModel
from cellctl.vision.poses import pose4_to_matrix, wrap_deg
from cellctl.vision.recognizer import Recognizer


def stretched_grey(image_bgr: np.ndarray) -> np.ndarray:
    """Grey image stretched from its 1st to 99th percentile to 0–255 (SIFT's
    contrast threshold is absolute, so a 100 lx image would give no keypoints)."""
    grey = cv2.cvtColor(image_bgr, cv2.COLOR_BGR2GRAY).astype(np.float32)
    low, high = np.percentile(grey, (1, 99))
    return np.clip((grey - low) * (255.0 / max(high - low, 1.0)), 0, 255).astype(np.uint8)


@dataclass
class Estimate:
    x_mm: float
    y_mm: float
    z_mm: float
    theta_deg: float
    found: bool
    elapsed_ms: float
    evaluations: int = 0

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x_mm, self.y_mm, self.z_mm, self.theta_deg])


def found_at(recognizer: Recognizer, features, pose: np.ndarray) -> bool:
    """The recognizer's ``found`` criterion (all dots, unit scale) at ``pose``."""
    T = pose4_to_matrix(np.asarray(pose, float)[None])
    fitness, matched = recognizer.scorer.hue_fitness(T, features, details=True)
    photometric = float(recognizer.scorer.photometric_score(T, features)[0])
    criterion = recognizer.settings.found
    return bool(float(fitness[0]) / recognizer.scorer.max_fitness >= criterion.min_normalized_fitness
                and float(matched[:, 0].min()) >= criterion.min_matched_fraction
                and photometric >= criterion.min_photometric_score)


class CMASearch:
    """CMA-ES on the GA's fitness, in the GA's box normalised to [0, 1]⁴."""

    def __init__(self, recognizer: Recognizer, popsize: int = 60, max_evaluations: int = 4800,
                 sigma0: float = 0.3) -> None:
        s = recognizer.settings
        self.recognizer = recognizer
        self.lower = np.array([s.x_range_mm[0], s.y_range_mm[0], s.z_range_mm[0], s.theta_range_deg[0]])
        self.upper = np.array([s.x_range_mm[1], s.y_range_mm[1], s.z_range_mm[1], s.theta_range_deg[1]])
        self.popsize, self.max_evaluations, self.sigma0 = popsize, max_evaluations, sigma0

    def recognize(self, left_bgr: np.ndarray, right_bgr: np.ndarray, seed: int = 0) -> Estimate:
        rec = self.recognizer
        start = time.perf_counter()
        features = rec.scorer.features(left_bgr, right_bgr)
        span = self.upper - self.lower

        def fitness(unit: np.ndarray) -> np.ndarray:
            return rec.ga_scorer.hue_fitness(pose4_to_matrix(self.lower + unit * span), features)

        options = {"bounds": [0.0, 1.0], "popsize": self.popsize, "maxfevals": self.max_evaluations,
                   "seed": int(seed) + 1, "verbose": -9, "tolflatfitness": 20}
        es = cma.CMAEvolutionStrategy(np.full(4, 0.5), self.sigma0, options)
        best_unit, best_value, evaluations = np.full(4, 0.5), -np.inf, 0
        while not es.stop():
            candidates = np.array(es.ask())
            values = fitness(candidates)
            evaluations += len(candidates)
            if values.max() > best_value:
                best_value, best_unit = float(values.max()), candidates[int(values.argmax())].copy()
            es.tell(list(candidates), list(-values))     # cma minimises
        pose = self.lower + best_unit * span
        pose[3] = wrap_deg(pose[3])
        found = found_at(rec, features, pose)
        elapsed = (time.perf_counter() - start) * 1000.0
        return Estimate(*map(float, pose), found=found, elapsed_ms=elapsed, evaluations=evaluations)


class FeatureBaseline:
    """SIFT (or ORB) + RANSAC PnP per hand camera against the model photo."""

    def __init__(self, cameras, model: PhotoModel, photo_bgr: np.ndarray, min_inliers: int = 12,
                 ratio: float = 0.75, detector: str = "sift") -> None:
        self.min_inliers, self.ratio = min_inliers, ratio
        if detector == "orb":
            self.detector = cv2.ORB_create(nfeatures=1500)
            self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        elif detector == "sift":
            self.detector = cv2.SIFT_create(nfeatures=1500)
            self.matcher = cv2.BFMatcher(cv2.NORM_L2)
        else:
            raise ValueError(f"detector must be 'sift' or 'orb', got {detector!r}")
        model_camera = PinholeCamera.from_config(cameras.model)
        self.hand = [PinholeCamera.from_config(cameras.left), PinholeCamera.from_config(cameras.right)]
        # The template: the item region of the model photo (hull of the model's dots).
        mask = np.zeros(photo_bgr.shape[:2], np.uint8)
        hull = cv2.convexHull(np.vstack([model.inner.uv, model.outer.uv]).astype(np.float32))
        cv2.fillConvexPoly(mask, np.round(hull).astype(np.int32), 255)
        mask = cv2.erode(mask, np.ones((9, 9), np.uint8))
        keypoints, self.descriptors = self.detector.detectAndCompute(stretched_grey(photo_bgr), mask)
        uv = np.array([k.pt for k in keypoints], np.float64).reshape(-1, 2)
        # Metric positions in Σ_M: back-projected onto the top surface at the nominal thickness.
        depth = model.belt_distance_mm - model.nominal_thickness_mm
        origin = model_camera.back_project_to_depth(np.array([model.origin_px]), depth)[0]
        points = model_camera.back_project_to_depth(uv, depth) - origin if len(uv) else np.zeros((0, 3))
        points[:, 2] = 0.0
        self.points_model = points.astype(np.float32)

    def _camera_pose(self, camera: PinholeCamera, image_bgr: np.ndarray) -> tuple[np.ndarray | None, int]:
        keypoints, descriptors = self.detector.detectAndCompute(stretched_grey(image_bgr), None)
        if descriptors is None or self.descriptors is None or len(keypoints) < 4 or len(self.points_model) < 4:
            return None, 0
        pairs = self.matcher.knnMatch(self.descriptors, descriptors, k=2)
        good = [p[0] for p in pairs if len(p) == 2 and p[0].distance < self.ratio * p[1].distance]
        if len(good) < 6:
            return None, len(good)
        objects = self.points_model[[m.queryIdx for m in good]]
        pixels = np.array([keypoints[m.trainIdx].pt for m in good], np.float32)
        ok, rvec, tvec, inliers = cv2.solvePnPRansac(objects, pixels, camera.K, camera.dist, iterationsCount=300,
                                                     reprojectionError=3.0, confidence=0.999,
                                                     flags=cv2.SOLVEPNP_IPPE)
        if not ok or inliers is None or len(inliers) < 4:
            return None, 0 if inliers is None else len(inliers)
        index = inliers.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(objects[index], pixels[index], camera.K, camera.dist, rvec, tvec)
        if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))):
            return None, 0     # the LM refinement diverged (degenerate inliers)
        T_cam_model = np.eye(4)
        T_cam_model[:3, :3], T_cam_model[:3, 3] = cv2.Rodrigues(rvec)[0], tvec.ravel()
        T_hand_model = camera.T_hand_cam @ T_cam_model
        theta = np.degrees(np.arctan2(T_hand_model[1, 0], T_hand_model[0, 0]))
        return np.array([*T_hand_model[:3, 3], theta]), len(index)

    def recognize(self, left_bgr: np.ndarray, right_bgr: np.ndarray, seed: int = 0) -> Estimate:
        start = time.perf_counter()
        estimates = [self._camera_pose(cam, img) for cam, img in zip(self.hand, (left_bgr, right_bgr))]
        usable = [(pose, n) for pose, n in estimates if pose is not None and n >= self.min_inliers]
        if usable:
            weights = np.array([n for _, n in usable], float)
            poses = np.array([p for p, _ in usable])
            xyz = (poses[:, :3] * weights[:, None]).sum(axis=0) / weights.sum()
            angles = np.radians(poses[:, 3])
            theta = np.degrees(np.arctan2((np.sin(angles) * weights).sum(), (np.cos(angles) * weights).sum()))
            pose, found = np.array([*xyz, theta]), True
        else:
            pose, found = np.full(4, np.nan), False
        elapsed = (time.perf_counter() - start) * 1000.0
        return Estimate(*map(float, pose), found=found, elapsed_ms=elapsed)
