"""Timing of the cameras: grabs from the simulated cell's frame server, the
synchronized stereo pair, and the trigger skew of an OpenCV pair.

Writes docs/camera-timing.md.  Run from the repository root:

    .venv/bin/python bench/camera_grab.py [--count 30]

Goals (not asserted in tests): a simulated hand-camera grab (render + PNG over
loopback + decode) well under the recognizer's budget of one pick cycle
(< 100 ms on the 2-core CI machine), a synchronized pair with zero skew (one
plant instant), and an OpenCV pair whose trigger skew stays far below the
5 ms ``pair_max_skew_s`` of config/cell.sim.yaml.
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
from drivers.camera import StereoPair  # noqa: E402
from drivers.camera.opencv import OpenCVCamera  # noqa: E402
from sim_backends.camera import SimCamera  # noqa: E402
from sim_backends.camera_server import start_camera_server  # noqa: E402
from sim_backends.clock import SimClock  # noqa: E402
from sim_backends.plant import Plant  # noqa: E402
from sim_backends.plant.items import Items  # noqa: E402
from sim_backends.scene import benchmark_items  # noqa: E402


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))]


def timed(fn, count: int) -> list[float]:
    fn()  # warm the renderer's caches
    out = []
    for _ in range(count):
        start = time.perf_counter()
        fn()
        out.append((time.perf_counter() - start) * 1e3)
    return out


def row(name: str, ms: list[float]) -> str:
    return f"| {name} | {statistics.median(ms):.1f} | {percentile(ms, 0.95):.1f} | {max(ms):.1f} |"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--count", type=int, default=30)
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "camera-timing.md")
    args = parser.parse_args()

    calibration = load_cameras(REPO / "config" / "cameras.yaml")
    rows, skews = [], []
    with Plant(SimClock()) as plant:
        items = plant.add("items", Items())
        cloths = benchmark_items()
        items.load(cloths[0], x_mm=-700, y_mm=-900)
        items.load(cloths[5], x_mm=-700, y_mm=0, theta_deg=15)
        server = start_camera_server(plant, calibration)
        try:
            with SimCamera("model", server.url, image_size=calibration.model.image_size) as model:
                rows.append(row("sim model camera grab, 1280×960", timed(model.grab, args.count)))
            with SimCamera("left", server.url, image_size=calibration.left.image_size) as left:
                rows.append(row("sim left camera grab, 640×480", timed(left.grab, args.count)))
            pair = StereoPair(SimCamera("left", server.url), SimCamera("right", server.url))
            with pair:
                rows.append(row("sim stereo pair (one /pair request)", timed(pair.grab_pair, args.count)))
                sim_skew = pair.last_skew_s
            renders = server.renderer.renders
        finally:
            server.close()

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "pair.avi"
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (640, 480))
        rng = np.random.default_rng(0)
        for _ in range(20):
            writer.write(rng.integers(0, 255, (480, 640, 3), dtype=np.uint8))
        writer.release()
        pair = StereoPair(OpenCVCamera("left", str(path)), OpenCVCamera("right", str(path)))
        with pair:
            def grab():
                pair.grab_pair()
                skews.append(pair.last_skew_s * 1e3)

            rows.append(row("OpenCV pair on MJPG files, 640×480 (grab both, then retrieve)", timed(grab, args.count)))

    text = "\n".join(
        [
            "# Camera timing",
            "",
            f"Written by `bench/camera_grab.py --count {args.count}` on {platform.node()} "
            f"({os.cpu_count()} CPUs, Python {platform.python_version()}, OpenCV {cv2.__version__}); "
            f"1-minute load average at the end: {os.getloadavg()[0]:.1f} (other work shares these CPUs).",
            "Times in ms per call, measured by the caller (render + PNG encode + loopback HTTP + decode + checks).",
            "",
            "| what | median | p95 | max |",
            "|---|---|---|---|",
            *rows,
            "",
            f"- Simulated pair skew: {sim_skew * 1e3:.3f} ms (both cameras rendered at one plant instant).",
            f"- OpenCV pair trigger skew: median {statistics.median(skews):.3f} ms, max {max(skews):.3f} ms "
            "(|t_left − t_right| of the two grab() calls, run in parallel on the cameras' workers).",
            f"- Frames rendered by the server: {renders}.",
            "",
        ]
    )
    args.out.write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
