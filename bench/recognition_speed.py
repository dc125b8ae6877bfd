"""Recognition speed: batch mode (PNG decode included) beside an ORB + RANSAC PnP baseline.

Renders cloths of Table 1 with the scene renderer, writes the pairs as PNG
files, then in ONE process (model loaded once, like ``cellctl recognize
--pairs``) decodes and recognises each pair with the recognizer's defaults
(the code path the cycle runs), and decodes and solves the same pair with
the plain OpenCV feature baseline (ORB, Hamming ratio test, RANSAC PnP per
camera: ``bench/baselines.py``), alternating which goes first.  Every pair
is timed ``--repeat`` times; medians and 90th percentiles are over all.
Also times the GA alone per generation for 20 individuals (rod paper
Table 1: 1.7 ms/generation) and 60 (cloth paper).  Writes
docs/recognition_speed.md.

    .venv/bin/python bench/recognition_speed.py [--pairs 12] [--repeat 3] [--cpu 1] [--out docs/recognition_speed.md]

``--cpu N`` pins the process to core N (like ``taskset -c N``): one core,
as the target says.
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
sys.path.insert(0, str(Path(__file__).resolve().parent))

from baselines import FeatureBaseline  # noqa: E402

from cellctl.config.cameras import load_cameras  # noqa: E402
from cellctl.vision.camera import PinholeCamera  # noqa: E402
from cellctl.vision.photomodel import PhotoModel, build_photo_model  # noqa: E402
from cellctl.vision.poses import pose4_to_matrix  # noqa: E402
from cellctl.vision.recognizer import Recognizer  # noqa: E402
from cellctl.vision.search.ga import PRESETS, GeneticSearch  # noqa: E402
from sim_backends.demo import make_case  # noqa: E402
from sim_backends.scene import benchmark_items  # noqa: E402

STAGES = ("preprocess", "regions", "ga", "refine", "decide")


def percentiles(values) -> tuple[float, float]:
    return float(statistics.median(values)), float(np.percentile(values, 90))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=12, help="pairs per cloth model")
    parser.add_argument("--cloths", type=int, default=3, help="cloths of Table 1 (No.1 first)")
    parser.add_argument("--repeat", type=int, default=3, help="times each pair is timed")
    parser.add_argument("--cpu", type=int, default=None, help="pin the process to this core")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "recognition_speed.md")
    args = parser.parse_args()
    if args.cpu is not None:
        os.sched_setaffinity(0, {args.cpu})
    cameras = load_cameras(REPO / "config" / "cameras.yaml")
    model_camera = PinholeCamera.from_config(cameras.model)
    ours = {"wall": [], "cpu": [], "elapsed": []}
    orb = {"wall": [], "cpu": []}
    stages = {name: [] for name in STAGES}
    gens, attempts, orb_found, found = [], [], 0, 0
    errors_ga, errors_final, errors_orb = [], [], []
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
            baseline = FeatureBaseline(cameras, model, first.photo, detector="orb")
            warm_left, warm_right = cv2.imread(str(files[0][0])), cv2.imread(str(files[0][1]))
            recognizer.recognize(warm_left, warm_right, seed=0)  # warm-up (and numba's first load)
            baseline.recognize(warm_left, warm_right)

            def run_ours(k: int, left: Path, right: Path, record: bool) -> None:
                t0, c0 = time.perf_counter(), time.process_time()
                result = recognizer.recognize(cv2.imread(str(left)), cv2.imread(str(right)), seed=k)
                ours["wall"].append((time.perf_counter() - t0) * 1000)
                ours["cpu"].append((time.process_time() - c0) * 1000)
                ours["elapsed"].append(result.elapsed_ms)
                for name in STAGES:
                    stages[name].append(result.stage_ms[name])
                if record:
                    nonlocal found
                    found += result.found
                    gens.append(result.generations)
                    attempts.append(result.attempts)
                    for store, pose in ((errors_ga, result.ga_pose[:4]),
                                        (errors_final, [result.x_mm, result.y_mm, result.z_mm, result.theta_deg])):
                        error = np.asarray(pose, dtype=float) - truths[k]
                        error[3] = (error[3] + 180.0) % 360.0 - 180.0
                        store.append(error)

            def run_orb(k: int, left: Path, right: Path, record: bool) -> None:
                t0, c0 = time.perf_counter(), time.process_time()
                estimate = baseline.recognize(cv2.imread(str(left)), cv2.imread(str(right)))
                orb["wall"].append((time.perf_counter() - t0) * 1000)
                orb["cpu"].append((time.process_time() - c0) * 1000)
                if record and estimate.found:
                    nonlocal orb_found
                    orb_found += 1
                    error = estimate.pose - truths[k]
                    error[3] = (error[3] + 180.0) % 360.0 - 180.0
                    errors_orb.append(error)

            for repeat in range(args.repeat):
                for k, (left, right) in enumerate(files):
                    order = (run_ours, run_orb) if (k + repeat) % 2 == 0 else (run_orb, run_ours)
                    for run in order:
                        run(k, left, right, repeat == 0)

        # ms per GA generation, fixed 100 generations, on the last cloth's images.
        features = recognizer.scorer.features(cv2.imread(str(files[0][0])), cv2.imread(str(files[0][1])))
        per_generation = {}
        for name in ("table1", "paper"):
            config = PRESETS[name].model_copy(update={"max_generations": 100, "min_generations": 100, "patience": 1000})
            search = GeneticSearch(recognizer.search.lower, recognizer.search.upper, config)
            runs = []
            for seed in range(5):
                c0 = time.process_time()
                result = search.run(lambda p: recognizer.ga_scorer.hue_fitness(pose4_to_matrix(p), features),
                                    np.random.default_rng(seed))
                runs.append((time.process_time() - c0) * 1000 / result.generations)
            per_generation[name] = (config.population, statistics.median(runs))

    load = os.getloadavg()
    n = len(errors_final)

    def bound(errors) -> str:
        errors = np.array(errors).reshape(-1, 4)
        if len(errors) == 0:
            return " – | – | – | –"
        robust = np.median(np.abs(errors), axis=0)
        worst = np.abs(errors.mean(axis=0)) + 3 * errors.std(axis=0)
        return " | ".join(f"{m:.2f} / {w:.1f}" for m, w in zip(robust, worst))

    ours_cpu, orb_cpu = percentiles(ours["cpu"]), percentiles(orb["cpu"])
    ours_wall, orb_wall = percentiles(ours["wall"]), percentiles(orb["wall"])
    flags = "".join(f" --{name} {value}" for name, value, default in
                    (("pairs", args.pairs, 12), ("cloths", args.cloths, 3), ("repeat", args.repeat, 3),
                     ("cpu", args.cpu, None)) if value != default)
    n_dots = len(recognizer.ga_scorer.points)
    lines = [
        "# Recognition speed",
        "",
        "Written by `bench/recognition_speed.py` (do not edit by hand). Command:",
        "",
        "    .venv/bin/python bench/recognition_speed.py" + flags,
        "",
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, "
        f"Python {platform.python_version()}, numpy {np.__version__}, OpenCV {cv2.__version__}; "
        f"process pinned to {'core ' + str(args.cpu) if args.cpu is not None else 'no core'}; "
        f"load average at the end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f}. "
        "The cores are shared with other jobs, so absolute times are noisy: compare the two methods, "
        "which ran interleaved in the same process (CPU time is this process's; wall time includes waiting).",
        "",
        f"Batch mode, {n} pairs of 640×480 PNGs ({args.cloths} cloths of Table 1 × {args.pairs} scenes), "
        f"each timed {args.repeat}×, one process, model loaded once, PNG decode included. "
        "The recognizer runs with its defaults, the code path `cellctl recognize` and the cycle use.",
        "",
        "| ms per pair (decode + recognition) | median | 90th percentile |",
        "|---|---|---|",
        f"| recognizer, CPU | {ours_cpu[0]:.1f} | {ours_cpu[1]:.1f} |",
        f"| ORB + RANSAC PnP baseline, CPU | {orb_cpu[0]:.1f} | {orb_cpu[1]:.1f} |",
        f"| recognizer, wall | {ours_wall[0]:.1f} | {ours_wall[1]:.1f} |",
        f"| ORB + RANSAC PnP baseline, wall | {orb_wall[0]:.1f} | {orb_wall[1]:.1f} |",
        f"| recognizer `elapsed_ms` (recognition only, no decode) | {percentiles(ours['elapsed'])[0]:.1f} | "
        f"{percentiles(ours['elapsed'])[1]:.1f} |",
        "",
        f"The recognizer is **{orb_cpu[0] / ours_cpu[0]:.2f}×** as fast as the ORB baseline (median CPU ms, "
        f"{orb_wall[0] / ours_wall[0]:.2f}× by wall time). Targets: ≤ 33 ms median per pair, ≥ 2× the baseline.",
        "",
        "Stages (the recognizer's own per-stage clock, `stage_ms` of its result: CPU ms of its thread):",
        "",
        "| stage | median CPU ms | 90th percentile |",
        "|---|---|---|",
        *(f"| {label} | {percentiles(stages[name])[0]:.2f} | {percentiles(stages[name])[1]:.2f} |"
          for name, label in (("preprocess", "rectify at half size + preprocess (2 images)"),
                              ("regions", "candidate regions (blobs of both images, paired)"),
                              ("ga", "GA (Eq. 5), every region tried"),
                              ("refine", "refinement (NCC + outline), every region tried"),
                              ("decide", "found decision (all dots)"))),
        "",
        f"GA generations until the early stop: median {statistics.median(gens):.0f}, 90th percentile "
        f"{np.percentile(gens, 90):.0f}. Pairs that took more than one GA run: "
        f"{sum(a > 1 for a in attempts)} of {len(attempts)}. Found: recognizer {found} of {n}, "
        f"ORB baseline {orb_found} of {n}.",
        "",
        f"GA alone, CPU ms per generation (100 generations, {n_dots} dots per camera, 2 cameras):",
        "",
        "| preset | individuals | CPU ms per generation |",
        "|---|---|---|",
        *(f"| {name} | {pop} | {ms:.3f} |" for name, (pop, ms) in per_generation.items()),
        "",
        "Reference: the rod recognizer of the second paper took 1.7 ms per generation with 20 individuals.",
        "",
        "Accuracy on the same pairs (median |error| / |mean| + 3σ; x, y, z in mm, θ in deg; the ORB row over "
        "the pairs it accepted). The full accuracy study is bench/recognition_accuracy.py → docs/recognition.md.",
        "",
        "| method | x | y | z | θ |",
        "|---|---|---|---|---|",
        f"| GA alone (Eq. 5, fixed model scale) | {bound(errors_ga)} |",
        f"| GA + refinement (scale searched, both cameras) | {bound(errors_final)} |",
        f"| ORB + RANSAC PnP | {bound(errors_orb)} |",
        "",
    ]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
