"""The hand–eye pose planner: reachable, safe poses that see the board, tilted about
different axes; calibrating from images taken at them finds the true hand–eye transform."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from cellctl.calibration.geometry import invert, rotation_angle_deg
from cellctl.calibration.poses import board_outline, outline_in_image, plan_hand_eye_poses
from cellctl.calibration.report import hand_motion_warnings
from cellctl.config.cameras import load_cameras
from cellctl.kinematics.ik import Pa10Kinematics
from cellctl.motion.workspace import Workspace
from sim_backends.scene.board import render_board

from .conftest import NOMINAL, board_config, render_cameras
from .helpers import last_json, run

OBSERVATION_DEG = [0.0, -26.5, 0.0, -66.2, -180.0, 87.4, 0.0]   # config/cell.example.yaml


@pytest.fixture(scope="module")
def plan(scene):
    kin = Pa10Kinematics()
    workspace = Workspace(kin)
    cams = load_cameras(NOMINAL)
    poses, left_out = plan_hand_eye_poses(kin, workspace, cams, board_config(), scene.truth.T_base_board,
                                          np.radians(OBSERVATION_DEG))
    return kin, workspace, cams, poses, left_out


def test_planned_poses_are_reachable_safe_and_see_the_board(scene, plan):
    kin, workspace, cams, poses, left_out = plan
    assert len(poses) >= 10
    outline = board_outline(board_config())
    for pose in poses:
        assert np.allclose(kin.tool_pose(pose.joints_rad, "hand"), pose.T_base_hand, atol=1e-3)
        assert np.allclose(kin.tool_pose(pose.joints_rad, "flange"), pose.T_base_flange, atol=1e-3)
        assert kin.within_limits(pose.joints_rad)
        workspace.check_joints(pose.joints_rad)
        for cam in (cams.left, cams.right):
            T_cam_board = invert(pose.T_base_hand @ cam.T_hand_cam_array) @ scene.truth.T_base_board
            assert outline_in_image(cam.K_array, cam.dist_array, cam.image_size, T_cam_board, outline)
    assert max(p.tilt_deg for p in poses) >= 30.0
    figures, warnings = hand_motion_warnings(np.array([p.T_base_hand for p in poses]))
    assert warnings == [] and figures["second_axis_rms_deg"] > 10.0
    assert all("pose" in reason for reason in left_out)


def test_calibrating_at_the_planned_poses(scene, plan, tmp_path, capsys):
    """What ``calibrate run`` will do on the cell, minus the arm: images at the planned
    poses (true cameras), flange poses from the plan, hand-eye from the true intrinsics."""
    kin, _, _, poses, _ = plan
    board = board_config().cv_board
    left, right = render_cameras(scene.truth)
    lines = []
    for i, pose in enumerate(poses):
        names = (f"p{i:02d}L.png", f"p{i:02d}R.png")
        for cam, T_hand_cam, name in ((left, scene.truth.T_hand_left, names[0]),
                                      (right, scene.truth.T_hand_right, names[1])):
            image = render_board(cam.with_pose(pose.T_base_hand @ T_hand_cam), board, scene.truth.T_base_board,
                                 seed=500 + 2 * i + (cam is right))
            cv2.imwrite(str(tmp_path / name), image)
        lines.append(json.dumps({"left": names[0], "right": names[1], "T_base_flange": pose.T_base_flange.tolist()}))
    pairs = tmp_path / "pairs.jsonl"
    pairs.write_text("\n".join(lines) + "\n")
    flange = tmp_path / "flange_to_hand.json"
    flange.write_text(json.dumps(kin.tool_matrix("hand").tolist()))
    out = tmp_path / "out.yaml"
    code, stdout, err = run(capsys, "calibrate", "hand-eye", "--board", scene.board, "--pairs", pairs, "--cameras",
                            scene.true_cameras, "--out", out, "--flange-to-hand", flange, "--json")
    assert code == 0, err
    assert last_json(stdout)["pairs_used"] == len(poses)
    T = load_cameras(out).left.T_hand_cam_array
    E = invert(scene.truth.T_hand_left) @ T
    assert rotation_angle_deg(E[:3, :3]) < 0.05
    assert np.linalg.norm(T[:3, 3] - scene.truth.T_hand_left[:3, 3]) < 0.3


def test_the_plan_command_writes_poses_that_the_kinematics_agree_with(scene, tmp_path, capsys):
    out = tmp_path / "poses.jsonl"
    code, stdout, err = run(capsys, "calibrate", "plan", "--board", scene.board, "--cameras", NOMINAL,
                            "--board-xyz=-700,0,-180", "--out", out, "--json")
    assert code == 0, err
    report = last_json(stdout)
    lines = [json.loads(line) for line in out.read_text().splitlines()]
    assert len(lines) == report["poses"] >= 10 and report["warnings"] == []
    kin = Pa10Kinematics()
    for line in lines:
        assert np.allclose(kin.tool_pose(np.radians(line["joints_deg"]), "flange"), line["T_base_flange"], atol=1e-3)
    centre = np.array(report["T_base_board"]) @ [140.0, 100.0, 0.0, 1.0]
    assert np.allclose(centre[:3], [-700.0, 0.0, -180.0])


@pytest.mark.parametrize("args, expected", [
    (["--board-xyz=-700,0"], "--board-xyz: expected 3"),
    (["--board-xyz=-700,0,-180", "--near-joints", "0,0,0,0,0,0,400"], "--near-joints: outside the joint limits"),
    (["--board-xyz=-700,0,-180", "--max-tilt-deg", "80"], "--max-tilt-deg"),
    (["--board-xyz=3000,0,-180"], "usable pose(s), at least"),
])
def test_the_plan_command_refuses_bad_input_in_one_line(scene, tmp_path, capsys, args, expected):
    out = tmp_path / "poses.jsonl"
    code, _, err = run(capsys, "calibrate", "plan", "--board", scene.board, "--cameras", NOMINAL, *args, "--out", out)
    assert code == 2 and err.strip().count("\n") == 0 and expected in err, err
    assert not out.exists()


def test_the_chain_of_calibrate_run_at_the_planned_poses(scene, plan):
    """What ``calibrate run`` computes from its pairs, from the nominal file: stereo, hand-eye,
    then the joint refinement, where the arm's poses place every view."""
    from cellctl.calibration.detection import BoardDetector
    from cellctl.calibration.hand_eye import calibrate_hand_eye, refine_jointly
    from cellctl.calibration.poses import spread_evenly
    from cellctl.calibration.report import calibration_errors
    from cellctl.calibration.stereo import calibrate_stereo
    from cellctl.calibration.views import DropLog, PairDetections

    kin, _, nominal, poses, _ = plan
    board = board_config()
    detector = BoardDetector(board)
    left, right = render_cameras(scene.truth)
    pairs = []
    for i, pose in enumerate(spread_evenly(poses, 10)):
        images = [render_board(cam.with_pose(pose.T_base_hand @ T), board.cv_board, scene.truth.T_base_board,
                               seed=900 + 2 * i + k)
                  for k, (cam, T) in enumerate(((left, scene.truth.T_hand_left), (right, scene.truth.T_hand_right)))]
        (dl, _), (dr, _) = detector.detect(images[0]), detector.detect(images[1])
        pairs.append(PairDetections(f"pose {i + 1}", dl, dr, pose.T_base_flange))
    dropped = DropLog()
    stereo = calibrate_stereo(pairs, nominal, dropped, len(pairs))
    after_stereo = stereo.cameras(nominal)
    centre = 0.5 * board.square_mm * np.array([board.squares_x, board.squares_y, 0.0])
    hand_eye = calibrate_hand_eye(list(stereo.pairs), after_stereo, kin.tool_matrix("hand"), dropped, len(pairs),
                                  centre)
    joint, rms = refine_jointly(hand_eye, after_stereo)
    truth = load_cameras(scene.true_cameras)
    before, after = calibration_errors(truth, nominal), calibration_errors(truth, joint)
    assert len(dropped) == 0 and rms < 0.1
    # Ten views of a 24-corner board from one side: the principal point and the rig are
    # what such a set fixes least (measured 1.40 px, 0.11 deg / 0.74 mm).
    assert after["focal_pct"] < 0.1 and after["pp_px"] < 2.0, (before, after)
    assert after["rig_deg"] < 0.15 and after["rig_mm"] < 1.0, (before, after)
    assert after["hand_deg"] < 0.15 and after["hand_mm"] < 0.5, (before, after)
    assert all(after[k] < before[k] for k in before), (before, after)
