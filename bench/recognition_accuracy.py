"""Recognition accuracy on synthetic scenes: the cloth paper's experiments (§5).

Writes docs/recognition.md.  Run from the repository root:

    .venv/bin/python bench/recognition_accuracy.py            # full run (~20 min on 2 shared cores)
    .venv/bin/python bench/recognition_accuracy.py --quick    # ~1 min smoke version

For each of the 12 cloths of Table 1 (sizes, thicknesses): one model photo at
the model station (700 lx fluorescent, random offset and θ), the model built
from it; then for 5 illuminances × 2 light sources, ``--trials`` pick scenes:
the belt carries the item 900 mm on with a random slip (±30 mm) and a random
turn (θ over ±180°), the hand goes to the nominal observation pose for a
20 mm cloth with a random tilt ≤ 1°, and the stereo pair is recognised by

    (a) the paper's GA alone (recognizer with refinement and blob seeding off),
    (b) the full pipeline (GA + refinement, the recognizer's defaults),
    (c) CMA-ES on the GA's fitness (``bench/baselines.py``),
    (d) SIFT + RANSAC PnP per camera against the model photo.

The error is the estimate minus the exact pose of Σ_M in Σ_H
(``sim_backends.scene.truth``).  Per item and condition one negative pair is
added (alternately another cloth in the same place, and the empty belt) to
count false accepts.  Timing goals are reported, never asserted.

Beside that light grid, ``--conditions`` adds what a real cell adds, each its
own condition (``CONDITIONS``: 50 and 2000 lx, calibration error, an in-plane
warp, a 4° hand tilt, a neighbour 15 mm beside, motion blur + JPEG), with
``--condition-trials`` true pairs per item plus one negative; the calibration
condition is set beside what the calibration error alone implies.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from baselines import CMASearch, Estimate, FeatureBaseline  # noqa: E402

from cellctl.config.cameras import load_cameras  # noqa: E402
from cellctl.vision.camera import PinholeCamera  # noqa: E402
from cellctl.vision.photomodel import build_photo_model  # noqa: E402
from cellctl.vision.recognizer import Recognizer, RecognizerSettings  # noqa: E402
from cellctl.vision.refine import RefineSettings  # noqa: E402
from sim_backends.scene import Lighting, PlacedItem, RenderCamera, Scene, benchmark_items, render, world  # noqa: E402
from sim_backends.scene.rig import hand_camera_poses, model_camera_pose, nominal_hand_pose  # noqa: E402
from sim_backends.scene.truth import true_pose_in_hand  # noqa: E402

LUX = (100, 400, 700, 1000, 1300)
SOURCES = ("fluorescent", "led")
METHODS = {"ga": "(a) GA alone (paper)", "full": "(b) GA + refinement", "cma": "(c) CMA-ES, same fitness",
           "sift": "(d) SIFT + RANSAC PnP"}
AXES = ("x", "y", "z", "θ")
# What a real cell adds, each its own condition at 700 lx fluorescent unless it is the light itself.
CONDITIONS = {
    "lux50": "50 lx (below the paper's range; found: false allowed)",
    "lux2000": "2000 lx (above the paper's range, clipping; found: false allowed)",
    "calibration": "recognizer given intrinsics and hand–camera transforms off by a good calibration's error "
                   "(uniform within f ±0.3 %, principal point ±2 px, ±0.15° / ±0.6 mm)",
    "deformed": "the cloth warped in plane between model photo and pick (smooth, up to 3 mm)",
    "tilt4": "the hand tilted against the belt by up to 4° (recognizer in the 6-DOF pose space)",
    "neighbour": "a second cloth 15 mm beside the one picked, partly in view",
    "blur_jpeg": "motion blur 2–3 px, then JPEG quality 80 (MJPEG cameras)",
}
MISSES_ALLOWED = ("lux50", "lux2000")
TARGET = (2.0, 2.0, 5.0, 1.0)           # |mean| + 3σ goals of the project on every condition (mm, mm, mm, °)
PAPER_LIMIT = (10.0, 10.0, 30.0, 10.0)  # the cloth paper's figures (vision contract)
NOMINAL_THICKNESS_MM = 20.0             # the hand goes to the observation pose of a 20 mm cloth
BELT_TRAVEL_MM = world.PICK_STATION_Y_MM - world.MODEL_STATION_Y_MM

# Cloth paper (000_…), Table 2: 1000 recognitions at 700 lx; mean error (x, y, z, θ)
# and 3σ (x, y, z, θ) per cloth.
PAPER_TABLE_2 = {
    1: ((0.652, -0.565, -2.13, 0.274), (5.28, 3.42, 15.9, 3.84)),
    2: ((0.858, -1.20, -3.06, 1.86), (4.80, 5.82, 18.9, 7.38)),
    3: ((0.449, 0.136, -3.46, 0.379), (3.69, 3.03, 17.8, 2.83)),
    4: ((0.0494, 0.294, -4.26, 0.31), (3.45, 2.79, 19.5, 2.94)),
    5: ((0.244, 0.00557, -7.31, 0.908), (4.50, 3.75, 23.7, 6.21)),
    6: ((-1.08, 0.601, -6.75, 0.235), (6.36, 8.49, 22.5, 5.49)),
    7: ((0.197, 0.488, -5.80, 0.691), (3.27, 3.90, 21.2, 5.76)),
    8: ((0.453, -0.0191, -2.94, 0.128), (3.33, 3.75, 17.0, 3.06)),
    9: ((0.764, 0.683, -6.95, 0.360), (6.39, 3.51, 23.6, 4.35)),
    10: ((0.373, 0.598, -5.91, -0.159), (3.15, 6.39, 21.4, 5.28)),
    11: ((0.346, 0.586, -6.70, 0.205), (4.71, 4.29, 23.2, 3.84)),
    12: ((0.137, -0.120, -3.74, 0.0310), (6.36, 3.30, 19.2, 3.63)),
}


@dataclass
class Outcome:
    item: int
    lux: int
    source: str
    kind: str                 # "true", "other" or "empty"
    method: str
    found: bool
    elapsed_ms: float
    error: list[float] = field(default_factory=list)    # estimate − truth (x, y, z mm, θ °), true scenes only
    condition: str = "light"  # "light" (the paper's lux × source grid) or one of CONDITIONS


def wrap(angle: float) -> float:
    return float(-((-angle + 180.0) % 360.0 - 180.0))


def make_recognizers(cameras, model, photo):
    full = Recognizer(cameras, model)
    # The paper's search alone: no refinement, and the first generation random
    # (the recognizer's blob seeding is ours, not the paper's).
    paper = {"refine": RefineSettings(enabled=False)}
    if "seed_from_blob" in RecognizerSettings.model_fields:
        paper["seed_from_blob"] = False
    ga_only = Recognizer(cameras, model, RecognizerSettings(**paper))
    return {"ga": ga_only, "full": full, "cma": CMASearch(full), "sift": FeatureBaseline(cameras, model, photo)}


def run_method(name: str, method, left, right, seed: int) -> Estimate:
    result = method.recognize(left, right, seed=seed)
    return Estimate(result.x_mm, result.y_mm, result.z_mm, result.theta_deg, bool(result.found),
                    float(result.elapsed_ms))


def run(args) -> tuple[list[Outcome], dict]:
    cameras = load_cameras(args.cameras)
    model_pinhole = PinholeCamera.from_config(cameras.model)
    model_cam = RenderCamera.from_config(cameras.model, model_camera_pose(cameras.model.belt_distance_mm))
    items = benchmark_items()
    outcomes: list[Outcome] = []
    info = {"model_builds_ms": [], "render_pair_ms": []}
    selected = [i for i in args.items]
    for number in selected:
        item = items[number - 1]
        rng = np.random.default_rng([args.seed, number])
        at_photo = PlacedItem(item, x_mm=world.BELT_CENTRE_X_MM + rng.uniform(-40, 40),
                              y_mm=world.MODEL_STATION_Y_MM + rng.uniform(-30, 30), theta_deg=rng.uniform(-180, 180))
        model_light = Lighting(700, "fluorescent")
        background = render(model_cam, Scene(lighting=model_light, seed=int(rng.integers(1 << 30))))
        photo = render(model_cam, Scene([at_photo], lighting=model_light, seed=int(rng.integers(1 << 30))))
        start = time.perf_counter()
        model = build_photo_model(background, photo, model_pinhole, cameras.model.belt_distance_mm)
        info["model_builds_ms"].append((time.perf_counter() - start) * 1000)
        methods = {k: v for k, v in make_recognizers(cameras, model, photo).items() if k in args.methods}
        for lux in args.lux:
            for source in args.sources:
                for trial in range(args.trials + 1):
                    kind = "true" if trial < args.trials else ("other" if (number + lux // 100) % 2 else "empty")
                    trial_rng = np.random.default_rng([args.seed, number, lux, SOURCES.index(source), trial])
                    at_pick = at_photo.moved(dx_mm=trial_rng.uniform(-30, 30),
                                             dy_mm=BELT_TRAVEL_MM + trial_rng.uniform(-30, 30),
                                             dtheta_deg=trial_rng.uniform(-180, 180))
                    tilt_direction = trial_rng.uniform(0, 2 * np.pi)
                    tilt = trial_rng.uniform(0, 1.0)
                    T_world_hand = nominal_hand_pose(
                        world.BELT_Z_MM + NOMINAL_THICKNESS_MM, (world.BELT_CENTRE_X_MM, world.PICK_STATION_Y_MM),
                        tilt_deg=(tilt * np.cos(tilt_direction), tilt * np.sin(tilt_direction)))
                    if kind == "true":
                        shown = [at_pick]
                    elif kind == "other":
                        shown = [PlacedItem(items[number % len(items)], T_world_item=at_pick.T_world_item)]
                    else:
                        shown = []
                    scene = Scene(shown, Lighting(lux, source), seed=int(trial_rng.integers(1 << 30)),
                                  belt_position_mm=BELT_TRAVEL_MM + float(trial_rng.uniform(0, 300)))
                    T_left, T_right = hand_camera_poses(cameras, T_world_hand)
                    start = time.perf_counter()
                    left = render(RenderCamera.from_config(cameras.left, T_left), scene)
                    right = render(RenderCamera.from_config(cameras.right, T_right), scene)
                    info["render_pair_ms"].append((time.perf_counter() - start) * 1000)
                    truth = (np.array(true_pose_in_hand(model_cam, model.origin_px, at_photo, at_pick, T_world_hand))
                             if kind == "true" else None)
                    seed = int(trial_rng.integers(1 << 30))
                    for name, method in methods.items():
                        estimate = run_method(name, method, left, right, seed)
                        error = []
                        if truth is not None:
                            delta = estimate.pose - truth
                            delta[3] = wrap(delta[3]) if np.isfinite(delta[3]) else np.nan
                            error = [float(v) for v in delta]
                        outcomes.append(Outcome(number, lux, source, kind, name, estimate.found,
                                                estimate.elapsed_ms, error))
        for condition in args.conditions:
            outcomes += run_condition(args, cameras, condition, number, items, model, model_cam, at_photo, photo,
                                      methods, info)
        if args.progress:
            done = [o for o in outcomes if o.item == number and o.method == "full" and o.kind == "true"]
            misses = sum(not o.found for o in done)
            print(f"No.{number} done: {len(done)} true pairs, full-pipeline misses {misses}", file=sys.stderr, flush=True)
    return outcomes, info


def perturbed_cameras(cameras, rng: np.random.Generator):
    """The cameras as a good calibration would give them, each error uniform
    within its bound: focal lengths ±0.3 %, principal points ±2 px, each hand
    camera's T_hand_cam turned by up to 0.15° about a random axis and shifted
    by up to 0.6 mm in a random direction."""
    update = {}
    for side in ("left", "right"):
        cfg = getattr(cameras, side)
        K = cfg.K_array.copy()
        K[0, 0] *= 1 + rng.uniform(-0.003, 0.003)
        K[1, 1] *= 1 + rng.uniform(-0.003, 0.003)
        K[:2, 2] += rng.uniform(-2.0, 2.0, 2)
        axis, direction = rng.normal(size=3), rng.normal(size=3)
        T = cfg.T_hand_cam_array.copy()
        angle, shift = np.radians(rng.uniform(0, 0.15)), rng.uniform(0, 0.6)
        T[:3, :3] = cv2.Rodrigues(angle * axis / np.linalg.norm(axis))[0] @ T[:3, :3]
        T[:3, 3] += shift * direction / np.linalg.norm(direction)
        update[side] = cfg.model_copy(update={"K": K.tolist(), "T_hand_cam": T.tolist()})
    return cameras.model_copy(update=update)


def calibration_implied_bound(cameras, trials: int = 200, seed: int = 0) -> np.ndarray:
    """|mean| + 3σ (x, y, z, θ) of what the calibration errors of
    :func:`perturbed_cameras` alone do to a pose: a flat 150 mm grid of points
    at a random pick pose is projected with the true cameras, and the pose
    (and model scale, as the recognizer fits it) that best reprojects them
    through the perturbed cameras is solved for (least squares).  A perfect
    recognizer given that calibration reports this."""
    from scipy.optimize import least_squares

    from cellctl.vision.refine import scaled_matrices

    true = [PinholeCamera.from_config(cameras.left), PinholeCamera.from_config(cameras.right)]
    grid = np.mgrid[-75:76:15, -75:76:15].reshape(2, -1).T
    points = np.column_stack([grid, np.zeros(len(grid))]).astype(np.float64)
    errors = []
    for trial in range(trials):
        rng = np.random.default_rng([seed, 99, trial])
        pose = np.array([rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(665, 700), rng.uniform(-180, 180)])
        T = scaled_matrices(np.array([[*pose, 1.0]]), np.array([pose[2]]))[0]
        seen = [c.project(points, np.linalg.inv(c.T_hand_cam) @ T)[0][0] for c in true]
        given = perturbed_cameras(cameras, rng)
        wrong = [PinholeCamera.from_config(given.left), PinholeCamera.from_config(given.right)]

        def residual(v):
            Tv = scaled_matrices(np.array([v]), np.array([v[2]]))[0]
            return np.concatenate([(c.project(points, np.linalg.inv(c.T_hand_cam) @ Tv)[0][0] - uv).ravel()
                                   for c, uv in zip(wrong, seen)])

        errors.append(least_squares(residual, np.array([*pose, 1.0])).x[:4] - pose)
    return stats(np.array(errors))[2]


def neighbour_beside(target: PlacedItem, neighbour, rng: np.random.Generator, gap_mm: float = 15.0) -> PlacedItem:
    """``neighbour`` lying ``gap_mm`` beside ``target`` across or along the belt (either side), turned at random."""
    theta_t = np.arctan2(target.T_world_item[1, 0], target.T_world_item[0, 0])
    theta_n = rng.uniform(-np.pi, np.pi)

    def reach(item, theta, along_x: bool) -> float:
        a, b = item.size_mm[0] / 2, item.size_mm[1] / 2
        return abs(a * np.cos(theta)) + abs(b * np.sin(theta)) if along_x else abs(a * np.sin(theta)) + abs(b * np.cos(theta))

    along_x = bool(rng.random() < 0.5)
    distance = reach(target.item, theta_t, along_x) + reach(neighbour, theta_n, along_x) + gap_mm
    sign = rng.choice([-1.0, 1.0])
    x, y = target.T_world_item[0, 3], target.T_world_item[1, 3]
    return PlacedItem(neighbour, x_mm=x + sign * distance * along_x, y_mm=y + sign * distance * (not along_x),
                      theta_deg=float(np.degrees(theta_n)))


def run_condition(args, cameras, condition: str, number: int, items, model, model_cam, at_photo, photo,
                  methods: dict, info: dict) -> list[Outcome]:
    """``args.condition_trials`` true pairs and one negative (another cloth in place) of one condition."""
    from sim_backends.scene.camera_effects import jpeg, motion_blur

    outcomes = []
    lux = {"lux50": 50, "lux2000": 2000}.get(condition, 700)
    for trial in range(args.condition_trials + 1):
        kind = "true" if trial < args.condition_trials else "other"
        rng = np.random.default_rng([args.seed, number, 7, list(CONDITIONS).index(condition), trial])
        at_pick = at_photo.moved(dx_mm=rng.uniform(-30, 30), dy_mm=BELT_TRAVEL_MM + rng.uniform(-30, 30),
                                 dtheta_deg=rng.uniform(-180, 180))
        max_tilt = 4.0 if condition == "tilt4" else 1.0
        tilt, direction = rng.uniform(0, max_tilt), rng.uniform(0, 2 * np.pi)
        T_world_hand = nominal_hand_pose(
            world.BELT_Z_MM + NOMINAL_THICKNESS_MM, (world.BELT_CENTRE_X_MM, world.PICK_STATION_Y_MM),
            tilt_deg=(tilt * np.cos(direction), tilt * np.sin(direction)))
        item_here = at_pick.item.deformed(3.0, seed=int(rng.integers(1 << 30))) if condition == "deformed" else None
        shown_item = items[number % len(items)] if kind == "other" else (item_here or at_pick.item)
        shown = [PlacedItem(shown_item, T_world_item=at_pick.T_world_item)]
        if condition == "neighbour":
            shown.append(neighbour_beside(at_pick, items[(number + 1) % len(items)], rng))
        scene = Scene(shown, Lighting(lux, "fluorescent"), seed=int(rng.integers(1 << 30)),
                      belt_position_mm=BELT_TRAVEL_MM + float(rng.uniform(0, 300)))
        T_left, T_right = hand_camera_poses(cameras, T_world_hand)
        start = time.perf_counter()
        images = [render(RenderCamera.from_config(cameras.left, T_left), scene),
                  render(RenderCamera.from_config(cameras.right, T_right), scene)]
        if condition == "blur_jpeg":
            images = [jpeg(motion_blur(image, rng.uniform(2.0, 3.0), rng.uniform(0, 180)), 80) for image in images]
        info["render_pair_ms"].append((time.perf_counter() - start) * 1000)
        truth = (np.array(true_pose_in_hand(model_cam, model.origin_px, at_photo, at_pick, T_world_hand))
                 if kind == "true" else None)
        here = methods
        if condition == "calibration":
            here = {k: v for k, v in make_recognizers(perturbed_cameras(cameras, rng), model, photo).items()
                    if k in methods}
        elif condition == "tilt4" and "full" in methods:
            here = dict(methods, full=Recognizer(cameras, model, RecognizerSettings(pose_space="6dof")))
        seed = int(rng.integers(1 << 30))
        for name, method in here.items():
            estimate = run_method(name, method, *images, seed)
            error = []
            if truth is not None:
                delta = estimate.pose - truth
                delta[3] = wrap(delta[3]) if np.isfinite(delta[3]) else np.nan
                error = [float(v) for v in delta]
            outcomes.append(Outcome(number, lux, "fluorescent", kind, name, estimate.found, estimate.elapsed_ms,
                                    error, condition))
    return outcomes


# -- statistics -----------------------------------------------------------------

def stats(errors: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """mean, σ (ddof 1 when possible), |mean| + 3σ per axis; NaN rows left out."""
    errors = np.asarray(errors, float).reshape(-1, 4)
    errors = errors[np.isfinite(errors).all(axis=1)]
    if len(errors) == 0:
        nan = np.full(4, np.nan)
        return nan, nan, nan
    mean = errors.mean(axis=0)
    sigma = errors.std(axis=0, ddof=1) if len(errors) > 1 else np.zeros(4)
    return mean, sigma, np.abs(mean) + 3 * sigma


def accepted_errors(outcomes: list[Outcome]) -> np.ndarray:
    """Errors of true scenes the method accepted (found = true): what the robot would act on."""
    return np.array([o.error for o in outcomes if o.kind == "true" and o.found], float).reshape(-1, 4)


def fmt(value: float, digits: int = 2) -> str:
    return "–" if not np.isfinite(value) else f"{value:.{digits}f}"


def check(values: np.ndarray, limits) -> str:
    if not np.all(np.isfinite(values)):
        return "✘"
    return "✔" if all(v <= lim for v, lim in zip(values, limits)) else "✘"


def reproducing_flags(argv: list[str]) -> list[str]:
    """The flags that choose what is measured (not where it is written or how it is reported)."""
    kept, skip = [], False
    for arg in argv:
        if skip:
            skip = False
            continue
        name = arg.split("=", 1)[0]
        if name in ("--from-raw", "--raw", "--note"):
            skip = "=" not in arg
            continue
        if name == "--progress":
            continue
        kept.append(arg)
    return kept


def revision() -> str:
    """The commit measured, and whether the recognizer's sources differ from it."""
    import subprocess

    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=REPO, capture_output=True, text=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "cellctl/vision", "sim_backends/scene"],
                               cwd=REPO, capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + (" (cellctl/vision or sim_backends/scene modified)" if dirty else "")


def summarise(outcomes: list[Outcome], info: dict, args, wall_s: float) -> str:
    by = {}
    for o in outcomes:
        if o.condition == "light":
            by.setdefault(o.method, []).append(o)
    cell = [o for o in outcomes if o.condition != "light"]
    conditions = [(lux, source) for lux in args.lux for source in args.sources]
    lines = []
    command = "    .venv/bin/python bench/recognition_accuracy.py" + "".join(f" {a}" for a in reproducing_flags(args.argv))
    lines += ["# Recognition accuracy on synthetic scenes", "",
              "Reproduce (from the repository root):", "", command, "",
              f"Generated {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())} on {platform.machine()} "
              f"({platform.python_version()}), {wall_s / 60:.1f} min.  Items {format_items(args.items)} of Table 1; "
              f"{len(args.lux)} illuminances × {len(args.sources)} sources; {args.trials} true pairs per item and "
              f"condition plus one negative (another cloth or the empty belt); seed {args.seed}; "
              f"commit {args.revision}.", "",
              "Set-up (`bench/recognition_accuracy.py` docstring): the model photo of each cloth is taken once at "
              "700 lx fluorescent; pick scenes vary the light. Poses: slip ±30 mm, turn over ±180°, hand tilt ≤ 1°, "
              "the hand at the observation pose of a 20 mm cloth (so the true z is 665–700 mm). "
              "Errors are estimate − truth, in Σ_H (mm, °); statistics are over the pairs each method *accepted* "
              "(found = true) — a rejected item goes to the reject lane and is not picked; misses are counted apart.",
              "", f"Targets on every condition: |mean|+3σ ≤ {TARGET[0]:g} mm in x and y, ≤ {TARGET[2]:g} mm in z, "
              f"≤ {TARGET[3]:g}° in θ; no misses; no false accepts.  Paper (vision contract): ≤ 10 mm x, y, "
              "≤ 30 mm z, ≤ 10° θ, z biased toward the camera by 1–7 mm.", ""]
    # 1. methods side by side
    lines += ["## Methods side by side (all conditions pooled)", "",
              "| method | accepted / true | misses | false accepts: other cloth | empty belt | "
              "|mean|+3σ x | y | z | θ | worst condition |mean|+3σ x | y | z | θ | ms per pair median | p90 |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for method in args.methods:
        rows = by.get(method, [])
        if not rows:
            continue
        true = [o for o in rows if o.kind == "true"]
        other = [o for o in rows if o.kind == "other"]
        empty = [o for o in rows if o.kind == "empty"]
        _, _, bound = stats(accepted_errors(rows))
        worst = np.full(4, -np.inf)
        for lux, source in conditions:
            _, _, b = stats(accepted_errors([o for o in rows if o.lux == lux and o.source == source]))
            worst = np.fmax(worst, b)
        ms = np.array([o.elapsed_ms for o in rows])
        lines.append(
            f"| {METHODS[method]} | {sum(o.found for o in true)} / {len(true)} | {sum(not o.found for o in true)} | "
            f"{sum(o.found for o in other)} / {len(other)} | {sum(o.found for o in empty)} / {len(empty)} | "
            + " | ".join(fmt(v) for v in bound) + " | " + " | ".join(fmt(v) for v in worst) + " | "
            + f"{fmt(float(np.median(ms)), 0)} | {fmt(float(np.percentile(ms, 90)), 0)} |")
    lines += ["", "Gross errors among accepted pairs (|x| or |y| > 10 mm, |z| > 30 mm or |θ| > 10°): "
              + ", ".join(f"{METHODS[m].split(' ')[0]} {gross(by.get(m, []))}" for m in args.methods) + ".", "",
              "Misses split by what went wrong — the pose was right (within 10 mm / 30 mm / 10°) but `found` "
              "said no; the search ended elsewhere; or no pose at all: "
              + ", ".join(f"{METHODS[m].split(' ')[0]} {miss_kinds(by.get(m, []))}" for m in args.methods) + ".", "",
              "The same without the gross errors (a flip by ~180° of a nearly symmetric cloth dominates θ above):",
              "", "| method | gross / accepted | |mean|+3σ x | y | z | θ |", "|---|---|---|---|---|---|"]
    for method in args.methods:
        errors = accepted_errors(by.get(method, []))
        fine = np.array([e for e in errors if not is_gross(e)]).reshape(-1, 4)
        _, _, bound = stats(fine)
        lines.append(f"| {METHODS[method]} | {len(errors) - len(fine)} / {len(errors)} | "
                     + " | ".join(fmt(v) for v in bound) + " |")
    lines += [""]
    if "full" in by:
        lines += verdict(by["full"], conditions, args.items)
    # 2. per condition, full pipeline and GA, against targets
    for method in [m for m in ("full", "ga") if m in args.methods]:
        lines += [f"## Per condition — {METHODS[method]} (pooled over items; like Tables 3–4)", "",
                  "| lux | source | n | misses | false acc. | mean x | y | z | θ | σ x | y | z | θ | "
                  "|mean|+3σ x | y | z | θ | target | paper |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for lux, source in conditions:
            rows = [o for o in by.get(method, []) if o.lux == lux and o.source == source]
            true = [o for o in rows if o.kind == "true"]
            mean, sigma, bound = stats(accepted_errors(rows))
            lines.append(
                f"| {lux} | {source} | {sum(o.found for o in true)} | {sum(not o.found for o in true)} | "
                f"{sum(o.found for o in rows if o.kind != 'true')} | " + " | ".join(fmt(v) for v in mean) + " | "
                + " | ".join(fmt(v) for v in sigma) + " | " + " | ".join(fmt(v) for v in bound)
                + f" | {check(bound, TARGET)} | {check(bound, PAPER_LIMIT)} |")
        lines.append("")
    # 3. per item, like Table 2, beside the paper's Table 2
    if "full" in by:
        lines += ["## Per cloth — (b) GA + refinement, all conditions pooled, beside the paper's Table 2 (700 lx)", "",
                  "Each cell: ours / paper.  Mean error and 3σ (the paper's Table 2 lower row is 3σ).", "",
                  "| cloth | size, thickness | texture | misses | mean x | y | z | θ | 3σ x | y | z | θ | "
                  "|mean|+3σ x | y | z | θ |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        from sim_backends.scene import TABLE_1
        for number in args.items:
            rows = [o for o in by["full"] if o.item == number]
            mean, sigma, bound = stats(accepted_errors(rows))
            paper_mean, paper_3sigma = PAPER_TABLE_2[number]
            size, thickness, texture = TABLE_1[number - 1]
            lines.append(
                f"| No.{number} | {size[0]}×{size[1]}, {thickness} | {texture} | "
                f"{sum(not o.found for o in rows if o.kind == 'true')} | "
                + " | ".join(f"{fmt(m)} / {p:g}" for m, p in zip(mean, paper_mean)) + " | "
                + " | ".join(f"{fmt(3 * s)} / {p:g}" for s, p in zip(sigma, paper_3sigma)) + " | "
                + " | ".join(fmt(v) for v in bound) + " |")
        lines.append("")
        # 4. per item × condition, |mean|+3σ
        lines += ["## Per cloth and condition — (b) GA + refinement, |mean|+3σ (x, y, z mm; θ °) and misses", "",
                  "| cloth | " + " | ".join(f"{lux} {source[:3]}" for lux, source in conditions) + " |",
                  "|---|" + "---|" * len(conditions)]
        for number in args.items:
            cells = []
            for lux, source in conditions:
                rows = [o for o in by["full"] if o.item == number and o.lux == lux and o.source == source]
                _, _, bound = stats(accepted_errors(rows))
                misses = sum(not o.found for o in rows if o.kind == "true")
                cells.append("/".join(fmt(v, 1) for v in bound) + (f" **{misses} miss**" if misses else ""))
            lines.append(f"| No.{number} | " + " | ".join(cells) + " |")
        lines.append("")
    if cell:
        lines += cell_conditions(cell, args)
    render_ms = np.array(info.get("render_pair_ms") or [np.nan])
    builds_ms = np.array(info.get("model_builds_ms") or [np.nan])
    lines += ["## Notes", "",
              f"- Rendering a stereo pair took {fmt(float(np.median(render_ms)), 0)} ms (median; "
              f"{fmt(float(np.percentile(render_ms, 90)), 0)} ms p90); a model build "
              f"{fmt(float(np.median(builds_ms)), 0)} ms.  Times are wall clock on a machine shared "
              "with other jobs, single process.",
              "- (a) is the recognizer's GA with refinement off and its first generation random (the paper's "
              "search: 60 individuals, 4 × 12 bits, Eqs. 5–7); (b) searches each stereo-triangulated non-belt "
              "blob pair in turn (the best area match first) in its own GA box, a quarter of the first generation "
              "seeded there, then refines (images rectified at half size); (c) gets the GA's evaluation budget (60 × 80) "
              "and its box, started at the box centre; (d) uses the model photo's metric scale at the "
              "nominal 20 mm thickness, so its z inherits the ≤ 5 % scale error (no stereo).",
              "- σ of a cell with n < 10 pairs is a rough figure; the pooled tables are the ones to trust.",
              "- The scenes (`sim_backends/scene`): cloths as textured slabs with a wobbly outline, darker side "
              "walls and a soft shadow; OpenCV 5-coefficient distortion; fixed exposure (white ≈ 30 DN at 100 lx, "
              "clipping above ~850 lx), shot and read noise in every channel; both lamps 5000 K, LED ~22 % bluer relative to red "
              "under the camera's fixed white balance; glints of the lamps mirrored in the wrinkled bag, traced "
              "per camera."] + [f"- {note}" for note in args.note] + [""]
    return "\n".join(lines)


def cell_conditions(rows: list[Outcome], args) -> list[str]:
    """The conditions a real cell adds: every method on each, against the targets."""
    lines = ["## Conditions a real cell adds (each beside the light grid above)", "",
             f"Items {format_items(args.items)}; {args.condition_trials} true pairs per item and condition plus one "
             "negative (another cloth in the item's place, with the same condition). Targets: |mean|+3σ ≤ "
             f"{TARGET[0]:g} mm in x and y, ≤ {TARGET[2]:g} mm in z, ≤ {TARGET[3]:g}° in θ; no misses (but at 50 "
             "and 2000 lx); no false accepts anywhere.", ""]
    for condition in [c for c in CONDITIONS if any(o.condition == c for o in rows)]:
        lines.append(f"- **{condition}**: {CONDITIONS[condition]}")
    lines += ["", "| condition | method | accepted / true | misses | false accepts | gross among accepted | "
              "|mean|+3σ x | y | z | θ | ms median | target |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for condition in [c for c in CONDITIONS if any(o.condition == c for o in rows)]:
        for method in args.methods:
            here = [o for o in rows if o.condition == condition and o.method == method]
            if not here:
                continue
            true = [o for o in here if o.kind == "true"]
            false_accepts = sum(o.found for o in here if o.kind != "true")
            _, _, bound = stats(accepted_errors(here))
            misses = sum(not o.found for o in true)
            ok = (check(bound, TARGET) == "✔" and false_accepts == 0 and gross(here) == 0
                  and (misses == 0 or condition in MISSES_ALLOWED))
            ms = np.array([o.elapsed_ms for o in here])
            lines.append(f"| {condition} | {METHODS[method]} | {sum(o.found for o in true)} / {len(true)} | {misses} | "
                         f"{false_accepts} / {len(here) - len(true)} | {gross(here)} | "
                         + " | ".join(fmt(v) for v in bound) + f" | {fmt(float(np.median(ms)), 0)} | "
                         + ("✔" if ok else "✘") + " |")
    if any(o.condition == "calibration" for o in rows):
        implied = calibration_implied_bound(load_cameras(args.cameras))
        lines += ["", "The calibration error alone, for a perfect recognizer (`calibration_implied_bound`: the pose "
                  "that best reprojects the true image points through the given cameras, 200 draws): |mean|+3σ "
                  + " / ".join(fmt(v) for v in implied) + " (x, y, z mm, θ °). The recognizer reports poses in the "
                  "calibration it is given; what it adds on that condition is its usual error."]
    return lines + [""]


def verdict(rows: list[Outcome], conditions, items) -> list[str]:
    """Where (b) misses the project's targets, with the measured figures."""
    out = ["## Verdict for (b) against the targets", ""]
    failures = []
    for lux, source in conditions:
        here = [o for o in rows if o.lux == lux and o.source == source]
        _, _, bound = stats(accepted_errors(here))
        over = [f"{axis} {fmt(v)} > {lim:g}" for axis, v, lim in zip(AXES, bound, TARGET) if not v <= lim]
        misses = sum(not o.found for o in here if o.kind == "true")
        false_accepts = sum(o.found for o in here if o.kind != "true")
        if over or misses or false_accepts:
            failures.append(f"- {lux} lx {source}: " + "; ".join(
                over + ([f"{misses} of {sum(o.kind == 'true' for o in here)} true pairs missed"] if misses else [])
                + ([f"{false_accepts} false accepts"] if false_accepts else [])))
    if failures:
        out += ["Targets missed on these conditions (|mean|+3σ over the accepted pairs of all cloths):", ""] + failures
    else:
        out.append("All targets met on every condition.")
    worst_items = []
    for number in items:
        here = [o for o in rows if o.item == number]
        _, _, bound = stats(accepted_errors(here))
        misses = sum(not o.found for o in here if o.kind == "true")
        if misses or not all(v <= lim for v, lim in zip(bound, TARGET)):
            worst_items.append(f"No.{number} ({misses} misses; |mean|+3σ " + "/".join(fmt(v, 1) for v in bound) + ")")
    if worst_items:
        out += ["", "Cloths behind it: " + ", ".join(worst_items) + "."]
    return out + [""]


def is_gross(error) -> bool:
    e = np.asarray(error, float)
    return bool(not np.all(np.isfinite(e)) or abs(e[0]) > 10 or abs(e[1]) > 10 or abs(e[2]) > 30 or abs(e[3]) > 10)


def miss_kinds(rows: list[Outcome]) -> str:
    misses = [o for o in rows if o.kind == "true" and not o.found]
    none = sum(not np.all(np.isfinite(o.error)) for o in misses)
    wrong = sum(is_gross(o.error) for o in misses) - none
    return f"{len(misses) - wrong - none} right pose / {wrong} wrong pose" + (f" / {none} no pose" if none else "")


def gross(rows: list[Outcome]) -> int:
    errors = accepted_errors(rows)
    if len(errors) == 0:
        return 0
    return int(np.sum((np.abs(errors[:, 0]) > 10) | (np.abs(errors[:, 1]) > 10) | (np.abs(errors[:, 2]) > 30)
                      | (np.abs(errors[:, 3]) > 10)))


def format_items(items: list[int]) -> str:
    return "No.1–No.12" if list(items) == list(range(1, 13)) else ", ".join(f"No.{i}" for i in items)


def parse(argv: list[str]):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=6, help="true pairs per item and condition (default 6)")
    parser.add_argument("--quick", action="store_true", help="~1 min: cloths 1, 6, 10 at 100 and 1300 lx, both sources, 2 trials")
    parser.add_argument("--items", type=str, default="1-12", help="cloth numbers, e.g. 1-12 or 1,6,12")
    parser.add_argument("--lux", type=str, default=",".join(map(str, LUX)))
    parser.add_argument("--sources", type=str, default=",".join(SOURCES))
    parser.add_argument("--methods", type=str, default=",".join(METHODS))
    parser.add_argument("--conditions", type=str, default=",".join(CONDITIONS),
                        help="cell conditions beside the light grid (comma list, '' for none): " + ", ".join(CONDITIONS))
    parser.add_argument("--condition-trials", type=int, default=None,
                        help="true pairs per item and cell condition (default: --trials)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cameras", type=Path, default=REPO / "config" / "cameras.yaml")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "recognition.md")
    parser.add_argument("--raw", type=Path, default=None, help="also write every outcome as JSON lines here")
    parser.add_argument("--from-raw", type=Path, default=None,
                        help="rewrite the doc from an earlier --raw file (same selection flags) instead of running")
    parser.add_argument("--note", action="append", default=[], help="a line added under Notes (repeatable)")
    parser.add_argument("--progress", action="store_true", help="a line on stderr per cloth")
    args = parser.parse_args(argv)
    args.argv = argv
    if args.quick:
        args.items, args.lux, args.sources, args.trials = "1,6,10", "100,1300", "fluorescent,led", 2
        args.condition_trials = args.condition_trials or 2
    try:
        args.items = parse_items(args.items)
        args.lux = [int(v) for v in args.lux.split(",") if v]
        args.conditions = [c for c in args.conditions.split(",") if c]
        args.condition_trials = args.trials if args.condition_trials is None else args.condition_trials
        args.sources = [s for s in args.sources.split(",") if s]
        args.methods = [m for m in args.methods.split(",") if m]
    except ValueError as err:
        parser.error(str(err))
    bad = ([m for m in args.methods if m not in METHODS] + [s for s in args.sources if s not in SOURCES]
           + [c for c in args.conditions if c not in CONDITIONS])
    if bad or args.trials < 1 or not set(args.items) <= set(range(1, 13)):
        parser.error(f"bad --methods/--sources/--items/--trials: {bad or args.items or args.trials}")
    return args


def parse_items(text: str) -> list[int]:
    numbers: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            numbers += list(range(int(a), int(b) + 1))
        elif part:
            numbers.append(int(part))
    return numbers


def read_raw(path: Path) -> tuple[list[Outcome], dict, float]:
    """Outcomes (and run info, when present) of an earlier run's ``--raw`` file."""
    outcomes, info, wall = [], {"model_builds_ms": [], "render_pair_ms": []}, float("nan")
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        record = json.loads(line)
        if "info" in record:
            info, wall = record["info"], record["wall_s"]
        else:
            outcomes.append(Outcome(**record))
    return outcomes, info, wall


def main(argv: list[str] | None = None) -> int:
    args = parse(sys.argv[1:] if argv is None else argv)
    if args.from_raw:
        outcomes, info, wall = read_raw(args.from_raw)
        args.revision = info.get("revision", "unknown")
    else:
        args.revision = revision()
        start = time.perf_counter()
        outcomes, info = run(args)
        wall = time.perf_counter() - start
        info["revision"] = args.revision
    text = summarise(outcomes, info, args, wall)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="utf-8")
    if args.raw:
        with open(args.raw, "w", encoding="utf-8") as fh:
            for o in outcomes:
                fh.write(json.dumps(o.__dict__) + "\n")
            fh.write(json.dumps({"info": info, "wall_s": wall}) + "\n")
    print(f"wrote {args.out} ({len(outcomes)} outcomes, {wall / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
