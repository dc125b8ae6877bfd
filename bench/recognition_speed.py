"""Recognition speed: batch mode (PNG decode included) and ms per GA generation.

Renders cloths of Table 1 with the scene renderer, writes the pairs as PNG
files, then in ONE process (model loaded once, like ``cellctl recognize
--pairs``) decodes and recognises each pair.  Also times the GA alone per
generation for 20 individuals (rod paper Table 1: 1.7 ms/generation) and 60
(cloth paper).  Writes docs/recognition_speed.md.

    .venv/bin/python bench/recognition_speed.py [--pairs 12] [--out docs/recognition_speed.md]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from cellctl.config.cameras import load_cameras  # noqa: E402
from cellctl.vision.camera import PinholeCamera  # noqa: E402
from cellctl.vision.photomodel import PhotoModel, build_photo_model  # noqa: E402
from cellctl.vision.poses import pose4_to_matrix  # noqa: E402
from cellctl.vision.recognizer import Recognizer, RecognizerSettings  # noqa: E402
from cellctl.vision.search.ga import PRESETS, GeneticSearch  # noqa: E402
from sim_backends.demo import make_case  # noqa: E402
from sim_backends.scene import benchmark_items  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=12, help="pairs per cloth model")
    parser.add_argument("--cloths", type=int, default=3, help="cloths of Table 1 (No.1 first)")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "recognition_speed.md")
    args = parser.parse_args()
    cameras = load_cameras(REPO / "config" / "cameras.yaml")
    model_camera = PinholeCamera.from_config(cameras.model)
    wall, cpu, recog, gens, stages = [], [], [], [], {"features": [], "ga": [], "refine": []}
    attempts = []
    errors_ga, errors_final = [], []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for item in benchmark_items()[: args.cloths]:
            first = make_case(cameras, item, seed=100)
            model = build_photo_model(first.background, first.photo, model_camera, cameras.model.belt_distance_mm)
            model.save(folder / f"{item.name}.npz")
            files, truths = [], []
            for k in range(args.pairs):
                case = make_case(cameras, item, seed=100 + k) if k else first
                # Each pick scene is the same cloth; its model photo is the first case's.
                truths.append(np.array(first.truth_for_pick(case, model.origin_px)))
                left, right = folder / f"{item.name}_{k}_L.png", folder / f"{item.name}_{k}_R.png"
                cv2.imwrite(str(left), case.left)
                cv2.imwrite(str(right), case.right)
                files.append((left, right))
            # Batch mode: the model is loaded once; each pair is decoded and recognised.
            recognizer = Recognizer(cameras, PhotoModel.load(folder / f"{item.name}.npz"))
            recognizer.recognize(cv2.imread(str(files[0][0])), cv2.imread(str(files[0][1])), seed=0)  # warm-up
            for k, (left, right) in enumerate(files):
                t0, c0 = time.perf_counter(), time.process_time()
                result = recognizer.recognize(cv2.imread(str(left)), cv2.imread(str(right)), seed=k)
                wall.append((time.perf_counter() - t0) * 1000)
                cpu.append((time.process_time() - c0) * 1000)
                recog.append(result.elapsed_ms)
                gens.append(result.generations)
                attempts.append(result.attempts)
                for store, pose in ((errors_ga, result.ga_pose[:4]),
                                    (errors_final, [result.x_mm, result.y_mm, result.z_mm, result.theta_deg])):
                    error = np.asarray(pose, dtype=float) - truths[k]
                    error[3] = (error[3] + 180.0) % 360.0 - 180.0
                    store.append(error)
            # Stage split on one pair.
            L, R = cv2.imread(str(files[0][0])), cv2.imread(str(files[0][1]))
            t0 = time.process_time()
            features = recognizer.scorer.features(L, R)
            stages["features"].append((time.process_time() - t0) * 1000)
            t0 = time.process_time()
            recognizer.search.run(lambda p: recognizer.ga_scorer.hue_fitness(pose4_to_matrix(p), features),
                                  np.random.default_rng(0))
            stages["ga"].append((time.process_time() - t0) * 1000)
            no_refine = Recognizer(cameras, model, RecognizerSettings(refine={"enabled": False}))
            t0 = time.process_time()
            recognizer.recognize(L, R, seed=0)
            t_all = time.process_time() - t0
            t0 = time.process_time()
            no_refine.recognize(L, R, seed=0)
            t_ga = time.process_time() - t0
            stages["refine"].append(max(t_all - t_ga, 0.0) * 1000)

        # ms per GA generation, fixed 100 generations, on the last cloth's images.
        per_generation = {}
        for name in ("table1", "paper"):
            config = PRESETS[name].model_copy(update={"max_generations": 100, "min_generations": 100, "patience": 1000})
            search = GeneticSearch(recognizer.search.lower, recognizer.search.upper, config)
            runs, cpu_runs = [], []
            for seed in range(5):
                t0, c0 = time.perf_counter(), time.process_time()
                result = search.run(lambda p: recognizer.ga_scorer.hue_fitness(pose4_to_matrix(p), features),
                                    np.random.default_rng(seed))
                runs.append((time.perf_counter() - t0) * 1000 / result.generations)
                cpu_runs.append((time.process_time() - c0) * 1000 / result.generations)
            per_generation[name] = (config.population, statistics.median(runs), statistics.median(cpu_runs))

    load = os.getloadavg()

    def bound(errors) -> str:
        errors = np.array(errors)
        robust = np.median(np.abs(errors), axis=0)
        worst = np.abs(errors.mean(axis=0)) + 3 * errors.std(axis=0)
        return " | ".join(f"{m:.2f} / {w:.1f}" for m, w in zip(robust, worst))
    n_dots = len(recognizer.ga_scorer.points)
    lines = [
        "# Recognition speed",
        "",
        "Written by `bench/recognition_speed.py` (do not edit by hand). Command:",
        "",
        "    .venv/bin/python bench/recognition_speed.py" + (f" --pairs {args.pairs}" if args.pairs != 12 else ""),
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, "
        f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}; "
        f"load average during the run {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} "
        "(the cores are shared, so wall times include waiting; CPU time is this process's).",
        "",
        f"Batch mode, {len(wall)} pairs of 640×480 PNGs ({args.cloths} cloths of Table 1 × {args.pairs} scenes), "
        "one process, model loaded once, PNG decode included:",
        "",
        "| measure | median | 90th percentile |",
        "|---|---|---|",
        f"| wall ms per pair (decode + recognition) | {statistics.median(wall):.1f} | {np.percentile(wall, 90):.1f} |",
        f"| CPU ms per pair (decode + recognition) | {statistics.median(cpu):.1f} | {np.percentile(cpu, 90):.1f} |",
        f"| `elapsed_ms` (recognition only) | {statistics.median(recog):.1f} | {np.percentile(recog, 90):.1f} |",
        f"| GA generations until the early stop | {statistics.median(gens):.0f} | {np.percentile(gens, 90):.0f} |",
        "",
        f"Pairs that took a second GA run (the first fit's outline chamfer > 3 px or NCC < 0.85): "
        f"{sum(a > 1 for a in attempts)} of {len(attempts)}.",
        "",
        "Stages (median CPU ms over the cloths, one pair each):",
        "",
        "| image preprocessing (2 images) | GA alone (Eq. 5, early stop, no blob seed) | refinement + found decision |",
        "|---|---|---|",
        f"| {statistics.median(stages['features']):.1f} | {statistics.median(stages['ga']):.1f} | "
        f"{statistics.median(stages['refine']):.1f} |",
        "",
        f"GA alone, ms per generation (100 generations, {n_dots} dots per camera, 2 cameras):",
        "",
        "| preset | individuals | wall ms per generation | CPU ms per generation |",
        "|---|---|---|---|",
        *(f"| {name} | {pop} | {ms:.2f} | {cms:.2f} |" for name, (pop, ms, cms) in per_generation.items()),
        "",
        "Reference: the rod recognizer of the second paper took 1.7 ms per generation with 20 individuals.",
        "",
        "Accuracy of the two stages on the same pairs (median |error| / |mean| + 3σ; x, y, z in mm, θ in deg). "
        "The full accuracy study is bench/recognition_accuracy.py → docs/recognition.md.",
        "",
        "| stage | x | y | z | θ |",
        "|---|---|---|---|---|",
        f"| GA alone (Eq. 5, fixed model scale) | {bound(errors_ga)} |",
        f"| GA + refinement (scale searched, both cameras) | {bound(errors_final)} |",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
