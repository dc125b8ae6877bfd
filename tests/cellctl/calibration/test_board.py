"""The board file: a good one builds OpenCV's board, a malformed one is one line naming the key."""

from __future__ import annotations

import pytest
import yaml

from cellctl.calibration.board import load_board
from cellctl.errors import ConfigError
from cellctl.filelimits import MAX_CONFIG_BYTES

from .conftest import BOARD


def write(tmp_path, data) -> str:
    path = tmp_path / "board.yaml"
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data))
    return path


def test_the_contract_example_is_the_opencv_board(tmp_path):
    board = load_board(write(tmp_path, BOARD))
    assert board.cv_board.getChessboardSize() == (7, 5)
    assert board.corner_count == 24 == len(board.object_points)
    # Σ_B: origin at the outer corner of the first square, x along squares_x.
    assert board.object_points[0].tolist() == [40.0, 40.0, 0.0]
    assert board.object_points[1].tolist() == [80.0, 40.0, 0.0]
    assert board.object_points[6].tolist() == [40.0, 80.0, 0.0]


@pytest.mark.parametrize("change, key", [
    ({"type": "chessboard"}, "type"),
    ({"squares_x": 1}, "squares_x"),
    ({"squares_y": "five"}, "squares_y"),
    ({"square_mm": -40}, "square_mm"),
    ({"marker_mm": 40.0}, "marker_mm"),
    ({"dictionary": "DICT_9X9_1"}, "dictionary"),
    ({"dictionary": "DICT_4X4_50", "squares_x": 12, "squares_y": 10}, "dictionary"),
    ({"colour": "white"}, "colour"),
])
def test_a_malformed_board_names_the_key(tmp_path, change, key):
    with pytest.raises(ConfigError) as caught:
        load_board(write(tmp_path, {**BOARD, **change}))
    message = str(caught.value)
    assert "\n" not in message and key in message


def test_a_missing_key_is_named(tmp_path):
    data = dict(BOARD)
    del data["marker_mm"]
    with pytest.raises(ConfigError, match="marker_mm"):
        load_board(write(tmp_path, data))


def test_missing_not_yaml_and_oversized_files(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_board(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_board(write(tmp_path, "type: [charuco"))
    big = tmp_path / "big.yaml"
    with big.open("wb") as handle:
        handle.truncate(MAX_CONFIG_BYTES + 1)   # sparse: the size is refused before reading
    with pytest.raises(ConfigError, match="more than"):
        load_board(big)
