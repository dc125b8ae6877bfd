"""The cycle's vision adapter on the real photo-model recognizer (one rendered case),
in the caller's thread and in the recognition worker process."""

from __future__ import annotations

import os
from dataclasses import replace

import pytest

from cellctl.config.cameras import load_cameras
from cellctl.errors import InputError
from cellctl.ledger import Ledger, sha256_file
from cellctl.supervisor.vision_adapter import PhotoModelVision
from cellctl.vision.photomodel import PhotoModel
from sim_backends.demo import CAMERAS_PATH, demo_items, make_case


@pytest.fixture(scope="module")
def case():
    cameras = load_cameras(CAMERAS_PATH)
    return cameras, make_case(cameras, demo_items(1)[0], seed=3)


def test_build_then_recognize_and_record(case, tmp_path):
    cameras, scene = case
    vision = PhotoModelVision(cameras, scene.background, tmp_path / "models")
    files = vision.build_model("shirt/1", scene.photo)
    assert files.photo_path.parent.name == "shirt_1"  # no path separators from ids
    assert files.photo_path.stat().st_size > 0 and not list(files.photo_path.parent.glob("*.part"))
    pose = vision.recognize("shirt/1", scene.left, scene.right)
    truth = scene.truth(PhotoModel.load(files.model_path).origin_px)
    assert pose.found
    assert abs(pose.x_mm - truth[0]) < 5 and abs(pose.y_mm - truth[1]) < 5
    assert abs(pose.z_mm - truth[2]) < 15 and abs(pose.theta_deg - truth[3]) < 3
    with Ledger.open(tmp_path / "ledger.sqlite3") as ledger:
        ledger.add_item("shirt/1")
        record = ledger.record_model("shirt/1", photo_path=files.photo_path, model_path=files.model_path)
    assert record.model_sha256 == sha256_file(files.model_path)
    # After a restart (a new adapter), the saved model is used.
    again = PhotoModelVision(cameras, scene.background, tmp_path / "models")
    second = again.recognize("shirt/1", scene.left, scene.right)
    assert second.found and abs(second.x_mm - pose.x_mm) < 1.0


def test_an_item_never_modelled_is_a_clear_error(case, tmp_path):
    cameras, scene = case
    vision = PhotoModelVision(cameras, scene.background, tmp_path / "models")
    with pytest.raises(InputError):
        vision.recognize("ghost", scene.left, scene.right)


@pytest.mark.parametrize("seed", [3, 8])
def test_the_belt_offset_is_where_the_photo_shows_the_item_centre(seed, tmp_path):
    from sim_backends.scene import world

    cameras = load_cameras(CAMERAS_PATH)
    scene = make_case(cameras, demo_items(2)[1], seed=seed)
    vision = PhotoModelVision(cameras, scene.background, tmp_path / "models")
    vision.build_model("item", scene.photo)
    truth_mm = scene.at_photo.y_mm - world.MODEL_STATION_Y_MM  # downstream (+y world) of the camera axis
    assert vision.belt_offset_mm("item") == pytest.approx(truth_mm, abs=6.0)
    # From the saved model after a restart, and with the belt running the other way in the image.
    again = PhotoModelVision(cameras, scene.background, tmp_path / "models", belt_direction_px=(0.0, 1.0))
    assert again.belt_offset_mm("item") == pytest.approx(-vision.belt_offset_mm("item"), abs=1e-6)


def test_the_worker_process_gives_the_in_process_pose_and_errors(case, tmp_path):
    cameras, scene = case
    in_process = PhotoModelVision(cameras, scene.background, tmp_path / "models", seed=5)
    in_process.build_model("shirt/1", scene.photo)
    expected = in_process.recognize("shirt/1", scene.left, scene.right)
    with PhotoModelVision(cameras, scene.background, tmp_path / "models", seed=5, worker=True) as vision:
        pose = vision.recognize("shirt/1", scene.left, scene.right)
        with pytest.raises(InputError, match="model file not found"):
            vision.recognize("ghost", scene.left, scene.right)
        pid = vision.worker.pid
    assert pose.found and pose.elapsed_ms > 0
    assert replace(pose, elapsed_ms=0.0) == replace(expected, elapsed_ms=0.0)
    assert vision.worker.pid is None and not os.path.exists(f"/proc/{pid}")  # joined and reaped
