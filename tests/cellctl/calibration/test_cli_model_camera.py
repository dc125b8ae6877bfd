"""``cellctl calibrate model``: the entry camera's intrinsics and belt_distance_mm."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cellctl.calibration.model_camera import MIN_MODEL_VIEWS
from cellctl.config.cameras import load_cameras

from .conftest import write_model_scene
from .helpers import last_json, run


@pytest.fixture(scope="module")
def model_scene(tmp_path_factory):
    folder = tmp_path_factory.mktemp("model_camera")
    images, truth = write_model_scene(folder)
    return folder, images, truth


def test_model_camera_intrinsics_and_belt_distance(scene, model_scene, tmp_path, capsys):
    _, images, truth = model_scene
    out = tmp_path / "out.yaml"
    code, stdout, err = run(capsys, "calibrate", "model", "--board", scene.board, "--images", images,
                            "--cameras", scene.nominal, "--out", out, "--board-thickness-mm", "3", "--json")
    assert code == 0, err
    report = last_json(stdout)
    assert report["views_used"] == 12 and report["belt_distance_measured"]
    new, nominal = load_cameras(out), load_cameras(scene.nominal)
    assert new.left == nominal.left and new.right == nominal.right
    focal_error = np.abs(np.diag(new.model.K_array)[:2] / np.diag(truth.K)[:2] - 1)
    assert focal_error.max() < 0.0015                    # the start was 0.25-0.3 % off
    assert np.abs(new.model.K_array[:2, 2] - truth.K[:2, 2]).max() < 1.5
    # 4 mm off in the nominal file; found within 1 mm (the thickness added).
    assert new.model.belt_distance_mm == pytest.approx(truth.belt_distance_mm, abs=1.0)
    assert report["axis_tilt_deg"] == pytest.approx(truth.axis_tilt_deg, abs=0.15)


def test_model_camera_without_belt_views_keeps_the_distance_and_says_so(scene, model_scene, tmp_path, capsys):
    folder, images, _ = model_scene
    lines = [json.loads(line) for line in images.read_text().splitlines()]
    held = tmp_path / "held.jsonl"
    held.write_text("".join(json.dumps({"image": str(folder / e["image"])}) + "\n" for e in lines if not e["on_belt"]))
    out = tmp_path / "out.yaml"
    code, stdout, err = run(capsys, "calibrate", "model", "--board", scene.board, "--images", held,
                            "--cameras", scene.nominal, "--out", out, "--json")
    assert code == 0, err
    report = last_json(stdout)
    assert not report["belt_distance_measured"]
    assert load_cameras(out).model.belt_distance_mm == load_cameras(scene.nominal).model.belt_distance_mm
    assert any("on_belt" in w for w in report["warnings"])


def test_model_camera_bad_input(scene, model_scene, tmp_path, capsys):
    folder, images, _ = model_scene
    lines = [json.loads(line) for line in images.read_text().splitlines()]
    cases = [
        ([{"image": str(folder / e["image"])} for e in lines[: MIN_MODEL_VIEWS - 1]], f"at least {MIN_MODEL_VIEWS} needed"),
        ([{"image": str(folder / lines[0]["image"]), "on_belt": "yes"}], "on_belt must be true or false"),
        ([{"picture": "a.png"}], "missing or non-string key(s) image"),
        ([{"image": str(tmp_path / "gone.png")}], "file not found"),
        ([{"image": str(folder / "../stereo/nothing.png")}], "file not found"),
    ]
    for entries, expected in cases:
        path = tmp_path / "images.jsonl"
        path.write_text("".join(json.dumps(e) + "\n" for e in entries))
        out = tmp_path / "out.yaml"
        code, _, err = run(capsys, "calibrate", "model", "--board", scene.board, "--images", path,
                           "--cameras", scene.nominal, "--out", out)
        assert code == 2 and err.strip().count("\n") == 0 and expected in err, err
        assert not out.exists()
    # A hand camera's image is the wrong size for the model camera.
    path = tmp_path / "images.jsonl"
    path.write_text(json.dumps({"image": str(scene.stereo_pairs.parent / "s00L.png")}) + "\n")
    code, _, err = run(capsys, "calibrate", "model", "--board", scene.board, "--images", path,
                       "--cameras", scene.nominal, "--out", tmp_path / "out.yaml")
    assert code == 2 and "640 x 480" in err and "1280 x 960" in err
    code, _, err = run(capsys, "calibrate", "model", "--board", scene.board, "--images", images,
                       "--cameras", scene.nominal, "--out", tmp_path / "out.yaml", "--board-thickness-mm", "-1")
    assert code == 2 and "--board-thickness-mm" in err
