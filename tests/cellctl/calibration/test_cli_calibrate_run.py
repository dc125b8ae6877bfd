"""``cellctl calibrate run`` / ``install``: bad arguments are one line and exit 2 before
the daemon is asked; without a daemon, exit 3 naming the socket."""

from __future__ import annotations

import pytest

from .conftest import BOARD
from .helpers import run


@pytest.mark.parametrize(("args", "message"), [
    (["--board-xyz", "1,2"], "--board-xyz"),
    (["--board-xyz=-700,0,-180", "--poses", "2"], "--poses must be in [4, 60], got 2"),
    (["--board-xyz=-700,0,-180", "--max-tilt-deg", "75"], "--max-tilt-deg must be in [0, 60]"),
    (["--board-xyz=-700,0,-180", "--settle-s", "nan"], "--settle-s in [0, 10]"),
])
def test_bad_arguments_are_one_line_and_exit_2(tmp_path, capsys, args, message):
    board = tmp_path / "board.yaml"
    board.write_text(str(BOARD).replace("'", '"'))
    code, out, err = run(capsys, "calibrate", "run", "--board", board, *args, "--socket", tmp_path / "none.sock")
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err


def test_a_missing_board_file_is_exit_2(tmp_path, capsys):
    code, _, err = run(capsys, "calibrate", "run", "--board", tmp_path / "nope.yaml", "--board-xyz=-700,0,-180",
                       "--socket", tmp_path / "none.sock")
    assert code == 2 and "nope.yaml" in err


@pytest.mark.parametrize("command", [["run", "--board", "BOARD", "--board-xyz=-700,0,-180"], ["install", "cal-1"]])
def test_without_a_daemon_exit_3_names_the_socket(tmp_path, capsys, command):
    board = tmp_path / "board.yaml"
    board.write_text(str(BOARD).replace("'", '"'))
    args = [board if a == "BOARD" else a for a in command]
    code, _, err = run(capsys, "calibrate", *args, "--socket", tmp_path / "none.sock")
    assert code == 3 and "none.sock" in err, err
