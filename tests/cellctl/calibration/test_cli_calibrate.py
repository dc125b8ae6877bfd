"""``cellctl calibrate stereo`` and ``hand-eye`` as the calibration contract says,
on rendered board scenes whose truth is known (conftest)."""

from __future__ import annotations

import contextlib
import io
import json
import shutil
import subprocess
import sys

import cv2
import numpy as np
import pytest

from cellctl.calibration.geometry import invert, rotation_angle_deg
from cellctl.cli import main
from cellctl.config.cameras import load_cameras

from .conftest import write_hand_eye_scene
from .helpers import last_json, run


def angle_and_distance(T_a, T_b):
    E = invert(T_a) @ T_b
    return rotation_angle_deg(E[:3, :3]), float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))


@pytest.fixture(scope="module")
def stereo_run(scene, tmp_path_factory):
    """One stereo calibration from the nominal file (shared by the tests that read it;
    capsys is per test, so the output is captured here)."""
    out = tmp_path_factory.mktemp("stereo") / "out.yaml"
    coverage = out.parent / "coverage.png"
    stdout, stderr = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        try:
            main(["calibrate", "stereo", "--board", str(scene.board), "--pairs", str(scene.stereo_pairs),
                  "--cameras", str(scene.nominal), "--out", str(out), "--json", "--coverage", str(coverage)])
            code = 0
        except SystemExit as exit_:
            code = exit_.code
    return code, stdout.getvalue(), stderr.getvalue(), out, coverage


def test_stereo_json_and_the_cameras_file(scene, stereo_run):
    code, out, err, path, coverage = stereo_run
    assert code == 0, err
    report = last_json(out)
    for key in ("rms_px", "left_rms_px", "right_rms_px", "pairs_used", "baseline_mm"):
        assert key in report
    assert report["pairs_used"] == 10 and report["pairs_dropped"] == 0
    assert report["rms_px"] < 0.2
    nominal, new = load_cameras(scene.nominal), load_cameras(path)
    assert new.model == nominal.model                                   # copied
    assert new.left.T_hand_cam == nominal.left.T_hand_cam               # kept
    T_L_R = invert(new.left.T_hand_cam_array) @ new.right.T_hand_cam_array
    assert np.allclose(T_L_R, report["T_L_R"], atol=1e-6)               # right agrees with left
    assert report["baseline_mm"] == pytest.approx(np.linalg.norm(T_L_R[:3, 3]))
    assert coverage.stat().st_size > 0 and cv2.imread(str(coverage)).shape[0] == 480


def test_stereo_finds_the_true_cameras(scene, stereo_run):
    _, _, _, path, _ = stereo_run
    truth, new, nominal = scene.truth, load_cameras(path), load_cameras(scene.nominal)
    for K, cam, start in ((truth.K_left, new.left, nominal.left), (truth.K_right, new.right, nominal.right)):
        focal_error = np.abs(np.diag(cam.K_array)[:2] / np.diag(K)[:2] - 1)
        assert focal_error.max() < 0.002                 # the start was 0.3-0.4 % off
        assert np.abs(cam.K_array[:2, 2] - K[:2, 2]).max() < 2.0
        assert np.abs(cam.K_array[:2, 2] - K[:2, 2]).max() < np.abs(start.K_array[:2, 2] - K[:2, 2]).max()
    T_L_R = invert(new.left.T_hand_cam_array) @ new.right.T_hand_cam_array
    degrees, mm = angle_and_distance(truth.T_L_R, T_L_R)
    assert degrees < 0.15 and mm < 1.0                   # the start was 0.32 deg, 2.1 mm off


def test_stereo_drops_a_pair_without_the_board_and_an_inconsistent_pair(scene, tmp_path, capsys):
    lines = scene.stereo_pairs.read_text().splitlines()
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640, 3), 90, np.uint8))
    first, second = json.loads(lines[0]), json.loads(lines[1])
    folder = scene.stereo_pairs.parent
    mixed = [
        json.dumps({"left": str(folder / first["left"]), "right": str(blank)}),
        # Both images show the board, but not at the same moment: the rig does not fit it.
        json.dumps({"left": str(folder / first["left"]), "right": str(folder / second["right"])}),
    ] + [json.dumps({k: str(folder / v) for k, v in json.loads(line).items()}) for line in lines]
    pairs = tmp_path / "pairs.jsonl"
    pairs.write_text("\n".join(mixed) + "\n")
    out = tmp_path / "out.yaml"
    code, stdout, err = run(capsys, "calibrate", "stereo", "--board", scene.board, "--pairs", pairs,
                            "--cameras", scene.nominal, "--out", out, "--json")
    assert code == 0, err
    report = last_json(stdout)
    assert report["pairs_used"] == 10 and report["pairs_dropped"] == 2
    reasons = {d["pair"]: d["reason"] for d in report["dropped"]}
    assert reasons["line 1"] == "board not found in the right image"
    assert reasons["line 2"].startswith("outlier: reprojection RMS")
    assert "dropped line 2: outlier" in err


def test_hand_eye_with_true_intrinsics_finds_the_true_hand_eye(scene, tmp_path, capsys):
    out = tmp_path / "out.yaml"
    code, stdout, err = run(capsys, "calibrate", "hand-eye", "--board", scene.board, "--pairs",
                            scene.hand_eye_pairs, "--cameras", scene.true_cameras, "--out", out, "--json")
    assert code == 0, err
    report = last_json(stdout)
    for key in ("rotation_residual_deg", "translation_residual_mm", "pairs_used", "T_base_board"):
        assert key in report
    assert report["pairs_used"] == 6
    new, given = load_cameras(out), load_cameras(scene.true_cameras)
    degrees, mm = angle_and_distance(scene.truth.T_hand_left, new.left.T_hand_cam_array)
    assert degrees < 0.05 and mm < 0.3
    # The pair stays rigid: the relative pose is the given one.
    T_L_R_given = invert(given.left.T_hand_cam_array) @ given.right.T_hand_cam_array
    T_L_R_new = invert(new.left.T_hand_cam_array) @ new.right.T_hand_cam_array
    assert np.allclose(T_L_R_given, T_L_R_new, atol=1e-9)
    assert new.left.K == given.left.K and new.right.dist == given.right.dist
    degrees, mm = angle_and_distance(scene.truth.T_base_board, np.array(report["T_base_board"]))
    assert degrees < 0.05 and mm < 0.5
    assert report["rotation_residual_deg"] < 0.1 and report["translation_residual_mm"] < 0.5


def test_hand_eye_after_stereo_from_the_nominal_file(scene, stereo_run, tmp_path, capsys):
    """The commissioning chain: stereo from the nominal file, then hand-eye from its output."""
    _, _, _, stereo_out, _ = stereo_run
    out = tmp_path / "out.yaml"
    code, stdout, err = run(capsys, "calibrate", "hand-eye", "--board", scene.board, "--pairs",
                            scene.hand_eye_pairs, "--cameras", stereo_out, "--out", out, "--json")
    assert code == 0, err
    new, nominal = load_cameras(out), load_cameras(scene.nominal)
    degrees, mm = angle_and_distance(scene.truth.T_hand_left, new.left.T_hand_cam_array)
    start_degrees, start_mm = angle_and_distance(scene.truth.T_hand_left, nominal.left.T_hand_cam_array)
    assert degrees < 0.15 and mm < 1.0
    assert degrees < start_degrees and mm < start_mm


def test_hand_eye_with_a_flange_to_hand_transform(scene, tmp_path, capsys):
    T_flange_hand = np.eye(4)
    T_flange_hand[:3, :3] = cv2.Rodrigues(np.radians([0.0, 0.0, 90.0]).reshape(3, 1))[0]
    T_flange_hand[:3, 3] = (0.0, 0.0, 120.0)
    pairs = write_hand_eye_scene(tmp_path, scene.truth, 5, seed=8, T_flange_hand=T_flange_hand)
    flange = tmp_path / "flange_to_hand.json"
    flange.write_text(json.dumps(T_flange_hand.tolist()))
    out = tmp_path / "out.yaml"
    code, stdout, err = run(capsys, "calibrate", "hand-eye", "--board", scene.board, "--pairs", pairs,
                            "--cameras", scene.true_cameras, "--out", out, "--flange-to-hand", flange, "--json")
    assert code == 0, err
    degrees, mm = angle_and_distance(scene.truth.T_hand_left, load_cameras(out).left.T_hand_cam_array)
    assert degrees < 0.05 and mm < 0.3


def test_the_console_script_refuses_bad_input_in_one_line(scene, tmp_path):
    """As a user runs it: the installed ``cellctl`` script, a missing pairs file."""
    cellctl = shutil.which("cellctl", path=str(sys.executable.rsplit("/", 1)[0]))
    assert cellctl is not None
    out = tmp_path / "out.yaml"
    done = subprocess.run([cellctl, "calibrate", "stereo", "--board", str(scene.board), "--pairs",
                           str(tmp_path / "none.jsonl"), "--cameras", str(scene.nominal), "--out", str(out)],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().count("\n") == 0 and "file not found" in done.stderr
    assert not out.exists()
