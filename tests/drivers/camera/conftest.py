"""Fixtures for the camera suites: a generated video, the frame server, and one
factory per backend so that the contract tests run unchanged on each."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pytest

from cellctl.config.cameras import load_cameras
from drivers.camera import Camera
from drivers.registry import resolve

REPO = Path(__file__).resolve().parents[3]
CAMERAS_YAML = REPO / "config" / "cameras.yaml"
VIDEO_SIZE = (160, 120)  # width, height: small keeps the suite fast
# A simulated grab is a render: leave room for a loaded 2-core machine.
SIM_OPTIONS = {"timeout_s": 5.0}


def write_video(path: Path, frames: list[np.ndarray], fps: float = 10.0, fourcc: str = "MJPG") -> Path:
    """Write ``frames`` (BGR) as an AVI with OpenCV's own writer (FFV1 is lossless)."""
    height, width = frames[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (width, height))
    assert writer.isOpened(), f"OpenCV cannot write {fourcc} here"
    for frame in frames:
        writer.write(frame)
    writer.release()
    return path


def noise_frames(count: int, size: tuple[int, int] = VIDEO_SIZE, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(20, 235, (size[1], size[0], 3), dtype=np.uint8) for _ in range(count)]


@pytest.fixture
def video_file(tmp_path: Path) -> Path:
    return write_video(tmp_path / "cells.avi", noise_frames(6))


@pytest.fixture(scope="module")
def calibration():
    return load_cameras(CAMERAS_YAML)


@pytest.fixture
def plant():
    from sim_backends.clock import SimClock
    from sim_backends.plant import Plant

    with Plant(SimClock(speed=1.0)) as running:
        yield running


@pytest.fixture
def frame_server(plant, calibration):
    scene = pytest.importorskip("sim_backends.scene", reason="the scene renderer is not in the tree yet")
    if not hasattr(scene, "render"):
        pytest.skip("sim_backends.scene has no render() yet")
    from sim_backends.camera_server import start_camera_server

    server = start_camera_server(plant, calibration)
    try:
        yield server
    finally:
        server.close()


@dataclass
class Backend:
    """How the contract suite builds a camera of one backend."""

    name: str
    make: Callable[..., Camera]  # (camera name, **options) -> Camera
    image_size: tuple[int, int]
    synchronized_pair: bool  # the pair shares one timestamp
    # What this backend's pair must stay under in a test on a shared 2-core
    # machine; the real figures are in docs/camera-timing.md.
    pair_skew_bound_s: float = 0.2


@pytest.fixture(params=["opencv", "opencv-url", "sim"])
def backend(request) -> Backend:
    if request.param == "opencv":
        path = request.getfixturevalue("video_file")
        cls = resolve("camera", "opencv")
        return Backend("opencv", lambda name, **kw: cls(name, str(path), **kw), VIDEO_SIZE, False)
    server = request.getfixturevalue("frame_server")
    calibration = request.getfixturevalue("calibration")
    if request.param == "opencv-url":
        # OpenCV's FFmpeg HTTP client on the frame server's snapshot URL: an
        # independent client of the simulated cameras.
        cls = resolve("camera", "opencv")
        size = tuple(calibration.left.image_size)
        # Two snapshot requests are rendered one after the other by the server,
        # so this pair's skew is about one render, not a trigger's.
        def make(name, **kw):
            return cls(name, f"{server.url}/frame/{name}", **{**SIM_OPTIONS, **kw})

        return Backend("opencv-url", make, size, synchronized_pair=False, pair_skew_bound_s=1.0)
    cls = resolve("camera", "sim")
    size = tuple(calibration.left.image_size)
    return Backend("sim", lambda name, **kw: cls(name, server.url, **{**SIM_OPTIONS, **kw}), size, True)
