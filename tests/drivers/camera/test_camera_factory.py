"""Cameras built from the ``cameras:`` section through the backend registry."""

from __future__ import annotations

import pytest

from cellctl.config.loader import load_yaml, model_from_data
from drivers.errors import DriverConfigError
from drivers.camera.config import CamerasSection
from drivers.camera.factory import make_camera, make_cameras

from .conftest import REPO, VIDEO_SIZE


def sim_cell_section() -> CamerasSection:
    data = load_yaml(REPO / "config" / "cell.sim.yaml")["cameras"]
    return model_from_data(data, CamerasSection, source="cell.sim.yaml: cameras")


def sizes(calibration) -> dict[str, list[int]]:
    return {name: getattr(calibration, name).image_size for name in ("model", "left", "right")}


def test_the_sim_cell_section_names_three_sim_cameras_and_the_rig():
    section = sim_cell_section()
    assert sorted(section.devices) == ["left", "model", "right"]
    assert all(d.backend == "sim" and d.source == "auto" for d in section.devices.values())
    assert section.calibration_path(REPO / "config" / "cell.sim.yaml") == REPO / "config" / "cameras.yaml"


def test_auto_sources_need_the_frame_server_url(calibration):
    with pytest.raises(DriverConfigError, match="'auto' needs the frame server URL"):
        make_cameras(sim_cell_section(), sizes(calibration))


def test_the_factory_builds_the_model_camera_and_the_pair(frame_server, calibration):
    model, pair = make_cameras(sim_cell_section(), sizes(calibration), source=frame_server.url)
    assert type(model).__name__ == "SimCamera" and pair.max_skew_s == 0.005
    with model, pair:
        frame = model.grab()
        left, right = pair.grab_pair()
    assert (frame.width, frame.height) == tuple(calibration.model.image_size)
    assert (left.width, left.height) == tuple(calibration.left.image_size) and right.camera == "right"


def test_a_lone_hand_camera_is_a_config_error(calibration):
    section = CamerasSection.model_validate({"devices": {"left": {"backend": "opencv", "source": "0"}}})
    with pytest.raises(DriverConfigError, match="configure both left and right"):
        make_cameras(section, sizes(calibration))


def test_opencv_options_reach_the_backend(video_file):
    section = CamerasSection.model_validate(
        {"devices": {"model": {"backend": "opencv", "source": str(video_file), "loop": False, "timeout_s": 0.7}}}
    )
    camera = make_camera("model", section.devices["model"], image_size=VIDEO_SIZE)
    assert type(camera).__name__ == "OpenCVCamera" and camera.loop is False and camera.timeout_s == 0.7
    with camera:
        assert (camera.grab().width, camera.grab().height) == VIDEO_SIZE
