"""The frame server's calibration board on the belt and its true cameras: a board laid
with ``POST /board`` is seen where the true cameras put it, and ``sim.camera_error``
moves the true cameras off the nominal file by a realistic calibration error."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from pathlib import Path

import cv2
import numpy as np
import pytest

from cellctl.calibration.board import BoardConfig
from cellctl.calibration.detection import BoardDetector
from cellctl.config.cameras import load_cameras
from cellctl.errors import ConfigError
from sim_backends.camera_server import start_camera_server, true_cameras
from sim_backends.clock import SimClock
from sim_backends.config import OBSERVATION_JOINTS_DEG, SimSection
from sim_backends.plant import Plant
from sim_backends.plant.arm import Arm
from sim_backends.plant.items import Items
from sim_backends.scene import RenderCamera
from sim_backends.scene.board import transform_points
from sim_backends.scene.camera_error import cameras_with_error

REPO = Path(__file__).resolve().parents[2]
NOMINAL = load_cameras(REPO / "config" / "cameras.yaml")
BOARD = {"type": "charuco", "squares_x": 9, "squares_y": 7, "square_mm": 30.0, "marker_mm": 22.0,
         "dictionary": "DICT_5X5_100"}


def _call(url: str, method: str = "GET", body: dict | None = None):
    request = urllib.request.Request(url, method=method, data=None if body is None else json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=30.0) as reply:
        return reply.status, reply.read(), dict(reply.headers)


@pytest.fixture
def served():
    truth = cameras_with_error(NOMINAL, "realistic")
    with Plant(SimClock(speed=1.0)) as plant:
        plant.add("items", Items())
        plant.add("arm", Arm(initial_rad=np.radians(OBSERVATION_JOINTS_DEG)))
        server = start_camera_server(plant, truth)
        try:
            yield server, truth
        finally:
            server.close()


def test_a_board_laid_on_the_belt_is_seen_where_the_true_cameras_put_it(served):
    server, truth = served
    assert json.loads(_call(server.url + "/board")[1]) is None
    _, body, _ = _call(server.url + "/board", "POST", {**BOARD, "x_mm": -690.0, "y_mm": 10.0, "yaw_deg": 8.0})
    T_world_board = np.array(json.loads(body)["T_world_board"])
    assert np.allclose(T_world_board[:3, 2], [0, 0, -1])   # face up: z_B into the belt
    assert json.loads(_call(server.url + "/board")[1])["yaw_deg"] == 8.0
    assert json.loads(_call(server.url + "/truth/cameras")[1])["left"]["K"] == truth.left.K

    detector = BoardDetector(BoardConfig.model_validate(BOARD))
    _, body, headers = _call(server.url + "/frame/left")
    image = cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR)
    detection, reason = detector.detect(image)
    assert detection is not None, reason
    renderer = server.renderer
    _, _, T_world_hand, _ = renderer._snapshot()
    cfg, T_world_cam = renderer.camera_pose("left", T_world_hand)
    expected = RenderCamera.from_config(cfg, T_world_cam).project(
        transform_points(T_world_board, detection.object_points))
    error = np.linalg.norm(detection.image_points - expected, axis=1)
    assert len(error) == 48 and float(np.sqrt(np.mean(error ** 2))) < 0.15
    # ... and not where the nominal file would put it (the error is there to be found).
    nominal = RenderCamera.from_config(NOMINAL.left, T_world_hand @ NOMINAL.left.T_hand_cam_array)
    off = np.linalg.norm(detection.image_points - nominal.project(transform_points(T_world_board,
                                                                                   detection.object_points)), axis=1)
    assert float(np.median(off)) > 1.0

    _call(server.url + "/board", "DELETE")
    _, body, _ = _call(server.url + "/frame/left")
    assert detector.detect(cv2.imdecode(np.frombuffer(body, np.uint8), cv2.IMREAD_COLOR))[0] is None


@pytest.mark.parametrize(("body", "message"), [
    ({**BOARD, "squares_x": 1}, "board: squares_x"),
    ({**BOARD, "dictionary": "DICT_NOPE"}, "board: dictionary"),
    ({**BOARD, "x_mm": "left"}, "must be finite numbers"),
    ({**BOARD, "colour": "red"}, "board: colour"),
])
def test_a_malformed_board_is_refused_with_the_key(served, body, message):
    server, _ = served
    with pytest.raises(urllib.error.HTTPError) as refused:
        _call(server.url + "/board", "POST", body)
    assert refused.value.code == 400 and message in json.loads(refused.value.read())["error"]
    assert json.loads(_call(server.url + "/board")[1]) is None


def test_the_camera_error_is_realistic_and_none_by_default():
    sim = SimSection()
    assert true_cameras(sim, NOMINAL) is NOMINAL
    for spec in ("realistic", 2, "3"):
        true = true_cameras(SimSection(camera_error=spec), NOMINAL)
        for side in ("left", "right"):
            nominal, cam = getattr(NOMINAL, side), getattr(true, side)
            focal = abs(cam.K_array[0, 0] / nominal.K_array[0, 0] - 1)
            centre = np.abs(cam.K_array[:2, 2] - nominal.K_array[:2, 2])
            shift = np.linalg.norm(cam.T_hand_cam_array[:3, 3] - nominal.T_hand_cam_array[:3, 3])
            assert 0 < focal <= 0.003 and np.all(centre <= 2.0) and 0 < shift < 3.0
        assert true.model == NOMINAL.model
    assert true_cameras(SimSection(camera_error=2), NOMINAL) != true_cameras(SimSection(camera_error=3), NOMINAL)


def test_true_cameras_from_a_file(tmp_path):
    path = tmp_path / "true.yaml"
    path.write_text((REPO / "config" / "cameras.yaml").read_text())
    sim = SimSection(true_cameras="true.yaml")
    assert true_cameras(sim, cameras_with_error(NOMINAL, 5), tmp_path / "cell.yaml") == NOMINAL
    with pytest.raises(ConfigError, match="give one of them"):
        true_cameras(SimSection(true_cameras="true.yaml", camera_error="realistic"), NOMINAL, tmp_path / "cell.yaml")


@pytest.mark.parametrize("spec", ["often", -1, True])
def test_a_bad_camera_error_names_the_choices(spec):
    from cellctl.config.loader import model_from_data

    with pytest.raises(ConfigError, match="camera_error: camera error must be none, realistic or a seed"):
        model_from_data({"camera_error": spec}, SimSection, source="cell.sim.yaml")


def test_sim_up_refuses_a_bad_camera_error():
    from typer.testing import CliRunner

    from cellctl.cli import app

    result = CliRunner().invoke(app, ["sim", "up", "--camera-error", "lots"])
    assert result.exit_code == 2 and "--camera-error: must be none, realistic or a seed" in result.output
