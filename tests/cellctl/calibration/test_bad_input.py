"""Bad input per the calibration contract: one line on stderr, exit 2, no OUT.yaml written."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from cellctl.filelimits import MAX_IMAGE_BYTES, MAX_PAIRS_BYTES
from cellctl.calibration.hand_eye import MIN_HAND_EYE_PAIRS
from cellctl.calibration.stereo import MIN_STEREO_PAIRS

from .conftest import BOARD
from .helpers import run


def absolute_lines(pairs_file, count=None):
    folder = pairs_file.parent
    lines = []
    for line in pairs_file.read_text().splitlines()[:count]:
        entry = json.loads(line)
        entry["left"], entry["right"] = str(folder / entry["left"]), str(folder / entry["right"])
        lines.append(entry)
    return lines


def write_lines(path, entries):
    path.write_text("".join((e if isinstance(e, str) else json.dumps(e)) + "\n" for e in entries))
    return path


def refused(capsys, command, scene, tmp_path, *, pairs=None, board=None, cameras=None, extra=()):
    """Run the command; assert exit 2, one stderr line, no OUT.yaml; return the line."""
    out = tmp_path / "out.yaml"
    pairs = pairs or (scene.stereo_pairs if command == "stereo" else scene.hand_eye_pairs)
    code, stdout, err = run(capsys, "calibrate", command, "--board", board or scene.board, "--pairs", pairs,
                            "--cameras", cameras or scene.nominal, "--out", out, *extra)
    assert code == 2, err
    assert err.strip() and err.strip().count("\n") == 0, err
    assert "Traceback" not in err
    assert not out.exists()
    return err.strip()


@pytest.mark.parametrize("command", ["stereo", "hand-eye"])
def test_missing_files(scene, tmp_path, capsys, command):
    assert "file not found" in refused(capsys, command, scene, tmp_path, board=tmp_path / "no_board.yaml")
    assert "file not found" in refused(capsys, command, scene, tmp_path, pairs=tmp_path / "no_pairs.jsonl")
    assert "file not found" in refused(capsys, command, scene, tmp_path, cameras=tmp_path / "no_cams.yaml")
    source = scene.stereo_pairs if command == "stereo" else scene.hand_eye_pairs
    entries = absolute_lines(source)
    entries[2]["right"] = str(tmp_path / "gone.png")
    line = refused(capsys, command, scene, tmp_path, pairs=write_lines(tmp_path / "p.jsonl", entries))
    assert "line 3: right image" in line and "file not found" in line


def test_a_malformed_board_file_names_the_key(scene, tmp_path, capsys):
    board = tmp_path / "board.yaml"
    board.write_text(yaml.safe_dump({**BOARD, "dictionary": "DICT_NOPE"}))
    assert "dictionary" in refused(capsys, "stereo", scene, tmp_path, board=board)


@pytest.mark.parametrize("line, expected", [
    ("{not json", "line 2: not valid JSON"),
    ("[1, 2]", "line 2: expected a JSON object"),
    ('{"left": "a.png"}', "line 2: missing or non-string key(s) right"),
    ('{"left": 3, "right": "b.png"}', "line 2: missing or non-string key(s) left"),
])
def test_a_malformed_pairs_line_names_its_number(scene, tmp_path, capsys, line, expected):
    entries = absolute_lines(scene.stereo_pairs)
    pairs = write_lines(tmp_path / "p.jsonl", [entries[0], line] + entries[1:])
    assert expected in refused(capsys, "stereo", scene, tmp_path, pairs=pairs)


@pytest.mark.parametrize("matrix, expected", [
    (None, "missing key T_base_flange"),
    (np.eye(3).tolist(), "must be 4x4"),
    ((np.eye(4) * 2).tolist(), "last row"),
    ([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]], "not orthonormal"),
    ([["a"] * 4] * 4, "not a 4x4 matrix of numbers"),
])
def test_a_malformed_flange_pose(scene, tmp_path, capsys, matrix, expected):
    entries = absolute_lines(scene.hand_eye_pairs)
    if matrix is None:
        del entries[1]["T_base_flange"]
    else:
        entries[1]["T_base_flange"] = matrix
    line = refused(capsys, "hand-eye", scene, tmp_path, pairs=write_lines(tmp_path / "p.jsonl", entries))
    assert "line 2: T_base_flange" in line or "line 2: missing key" in line
    assert expected in line


def test_a_malformed_flange_to_hand_file(scene, tmp_path, capsys):
    flange = tmp_path / "f.json"
    flange.write_text("[[1, 0], [0, 1]]")
    line = refused(capsys, "hand-eye", scene, tmp_path, extra=("--flange-to-hand", flange))
    assert "flange-to-hand" in line and "4x4" in line


@pytest.mark.parametrize("command, minimum", [("stereo", MIN_STEREO_PAIRS), ("hand-eye", MIN_HAND_EYE_PAIRS)])
def test_too_few_usable_pairs_names_the_minimum(scene, tmp_path, capsys, command, minimum):
    source = scene.stereo_pairs if command == "stereo" else scene.hand_eye_pairs
    entries = absolute_lines(source, minimum - 1)
    line = refused(capsys, command, scene, tmp_path, pairs=write_lines(tmp_path / "p.jsonl", entries))
    assert f"at least {minimum} needed" in line and f"{minimum - 1} usable pair(s)" in line


def test_too_few_after_dropping_says_why(scene, tmp_path, capsys):
    entries = absolute_lines(scene.stereo_pairs, MIN_STEREO_PAIRS)
    entries[0]["left"] = entries[0]["right"] = str(scene.board.parent / "s01R.png")
    blank = tmp_path / "blank.png"
    import cv2

    cv2.imwrite(str(blank), np.zeros((480, 640, 3), np.uint8))
    entries[1]["left"] = str(blank)
    line = refused(capsys, "stereo", scene, tmp_path, pairs=write_lines(tmp_path / "p.jsonl", entries))
    assert "board not found in the left image" in line and f"at least {MIN_STEREO_PAIRS} needed" in line


def test_empty_oversized_and_wrong_size_inputs(scene, tmp_path, capsys):
    empty = tmp_path / "empty.jsonl"
    empty.write_text("\n\n")
    assert "no lines" in refused(capsys, "stereo", scene, tmp_path, pairs=empty)
    big = tmp_path / "big.jsonl"
    with big.open("wb") as handle:
        handle.truncate(MAX_PAIRS_BYTES + 1)
    assert "more than" in refused(capsys, "stereo", scene, tmp_path, pairs=big)
    import cv2

    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((240, 320, 3), np.uint8))
    entries = absolute_lines(scene.stereo_pairs)
    entries[0]["left"] = str(small)
    line = refused(capsys, "stereo", scene, tmp_path, pairs=write_lines(tmp_path / "p.jsonl", entries))
    assert "320 x 240" in line and "640 x 480" in line
    huge = tmp_path / "huge.png"
    with huge.open("wb") as handle:
        handle.truncate(MAX_IMAGE_BYTES + 1)     # sparse: refused by its size, never read
    entries[0]["left"] = str(huge)
    line = refused(capsys, "stereo", scene, tmp_path, pairs=write_lines(tmp_path / "p.jsonl", entries))
    assert "line 1: left image" in line and "more than" in line
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"\x89PNG\r\n\x1a\n not an image")
    entries[0]["left"] = str(broken)
    line = refused(capsys, "stereo", scene, tmp_path, pairs=write_lines(tmp_path / "p.jsonl", entries))
    assert "not a readable image" in line


def test_a_failed_run_leaves_an_existing_out_file_alone(scene, tmp_path, capsys):
    out = tmp_path / "out.yaml"
    out.write_text("previous calibration\n")
    code, _, err = run(capsys, "calibrate", "stereo", "--board", tmp_path / "none.yaml", "--pairs",
                       scene.stereo_pairs, "--cameras", scene.nominal, "--out", out)
    assert code == 2 and out.read_text() == "previous calibration\n"
    code, _, err = run(capsys, "calibrate", "stereo", "--board", scene.board, "--pairs", scene.stereo_pairs,
                       "--cameras", scene.nominal, "--out", tmp_path / "no_folder" / "out.yaml")
    assert code == 2 and "does not exist" in err and err.strip().count("\n") == 0


def test_hand_eye_refuses_hand_motions_that_do_not_fix_it(scene, tmp_path, capsys):
    """Every pair at the same flange pose (only the images differ): nothing fixes T_hand_cam."""
    entries = absolute_lines(scene.hand_eye_pairs)
    for entry in entries[1:]:
        entry["T_base_flange"] = entries[0]["T_base_flange"]
    line = refused(capsys, "hand-eye", scene, tmp_path, pairs=write_lines(tmp_path / "p.jsonl", entries))
    assert "two different axes" in line
