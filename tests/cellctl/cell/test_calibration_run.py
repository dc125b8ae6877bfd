"""The rules of ``calibrate run`` and ``calibrate install`` that need no arm: the request's
checks, the refusals before anything moves, and the install (backup, once, only over
the file the run started from).  The whole run on the simulated cell is in
tests/cellctl/calibration/test_calibrate_run_on_cell.py."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest

from cellctl.cell.calibration_run import CalibrationRun, CalibrationRuns, RunRequest
from cellctl.config.cameras import load_cameras
from cellctl.daemon.protocol import RequestError, parse_request
from cellctl.errors import ConfigError, SupervisorError

REPO = Path(__file__).resolve().parents[3]
BOARD = {"type": "charuco", "squares_x": 9, "squares_y": 7, "square_mm": 30.0, "marker_mm": 22.0,
         "dictionary": "DICT_5X5_100"}


def _request(**changes) -> bytes:
    return json.dumps({"cmd": "calibrate_run", "board": BOARD, "board_xyz_mm": [-700, 0, -180], **changes}).encode()


def test_the_request_is_checked_at_the_api_edge():
    request = parse_request(_request(poses=6))
    assert request.poses == 6 and request.board.squares_x == 9 and request.max_tilt_deg == 35.0
    for bad, words in ((_request(poses=2), "poses"), (_request(board_xyz_mm=[1, 2]), "board_xyz_mm"),
                       (_request(board={**BOARD, "dictionary": "../etc"}), "board.dictionary"),
                       (_request(board={**BOARD, "squares_x": 1}), "board.squares_x"),
                       (_request(board_xyz_mm=[1e9, 0, 0]), "10000"), (_request(speed=3), "speed"),
                       (b'{"cmd": "calibrate_install", "run": "../x"}', "run")):
        with pytest.raises(RequestError, match=words):
            parse_request(bad)


class _Motion:
    """What the runs read of the manual motion before anything moves."""

    def __init__(self, homed: bool = True, motion: str = "idle") -> None:
        self._status = {"homed": {"S1": homed, "S2": True}, "motion": motion}

    def status(self) -> dict:
        return self._status


def _runs(tmp_path: Path, motion=None, refuse: str = "") -> CalibrationRuns:
    cameras = tmp_path / "cameras.yaml"
    if not cameras.exists():
        shutil.copyfile(REPO / "config" / "cameras.yaml", cameras)

    def require_manual_motion(what: str) -> None:
        if refuse:
            raise SupervisorError(f"{what} {refuse}")

    return CalibrationRuns(motion=motion or _Motion(), stereo=None, kin=None, workspace=None, cameras_file=cameras,
                           runs_folder=tmp_path / "runs", require_manual_motion=require_manual_motion)


REQUEST = RunRequest(board=BOARD, board_xyz_mm=(-700.0, 0.0, -180.0))


@pytest.mark.parametrize(("motion", "refuse", "words"), [
    (None, "refused in unit mode Production; switch to Maintenance or Manual", "refused in unit mode Production"),
    (_Motion(homed=False), "", "joints not homed (S1)"),
    (_Motion(motion="jogging"), "", "refused while the arm moves (jogging)"),
])
def test_a_run_is_refused_before_anything_moves(tmp_path, motion, refuse, words):
    runs = _runs(tmp_path, motion, refuse)
    with pytest.raises(SupervisorError, match=re.escape(words)):
        runs.start(REQUEST, lambda ok, reason: None)
    assert runs.current is None and not (tmp_path / "runs").exists()


def test_a_bad_board_is_refused_with_its_key(tmp_path):
    runs = _runs(tmp_path)
    with pytest.raises(ConfigError, match="dictionary"):
        runs.start(RunRequest(board={**BOARD, "dictionary": "DICT_NOPE"}, board_xyz_mm=(0.0, 0.0, 0.0)),
                   lambda ok, reason: None)


def _finished_run(runs: CalibrationRuns, tmp_path: Path, state: str = "done") -> CalibrationRun:
    """A run as it ends, without its thread: its candidate is the current file with a new focal length."""
    run = CalibrationRun("cal-1", REQUEST, motion=None, stereo=None, kin=None, workspace=None,
                         cameras_file=runs.cameras_file, folder=tmp_path / "runs" / "cal-1",
                         require_manual_motion=lambda what: None, done=lambda ok, reason: None)
    run.folder.mkdir(parents=True)
    data = load_cameras(runs.cameras_file).model_dump()
    data["left"]["K"][0][0] = 821.5
    candidate = run.folder / "cameras.yaml"
    candidate.write_text(json.dumps(data))
    run.state, run.candidate, run.result = state, candidate, {"change": {"left": {"fx": {"new": 821.5}}}}
    if state == "failed":
        run.error = "the move to pose 2/8 failed: following error"
    runs.current = run
    return run


def test_install_keeps_the_old_file_and_installs_once(tmp_path):
    runs = _runs(tmp_path)
    with pytest.raises(SupervisorError, match="no run 'cal-1' \\(no run since the daemon started\\)"):
        runs.install("cal-1")
    old = runs.cameras_file.read_text()
    _finished_run(runs, tmp_path)
    with pytest.raises(SupervisorError, match="no run 'cal-9' \\(the last run is cal-1\\)"):
        runs.install("cal-9")
    installed = runs.install("cal-1")
    assert Path(installed["backup"]).read_text() == old
    assert Path(installed["backup"]).parent == runs.cameras_file.parent
    assert load_cameras(runs.cameras_file).left.K[0][0] == 821.5
    assert installed["change"]["left"]["fx"]["new"] == 821.5 and runs.current.state == "installed"
    with pytest.raises(SupervisorError, match="already installed"):
        runs.install("cal-1")


def test_install_refuses_a_failed_run_and_a_changed_file(tmp_path):
    runs = _runs(tmp_path)
    _finished_run(runs, tmp_path, state="failed")
    with pytest.raises(SupervisorError, match="run cal-1 is failed \\(the move to pose 2/8 failed"):
        runs.install("cal-1")
    shutil.rmtree(tmp_path / "runs")
    _finished_run(runs, tmp_path)
    before = runs.cameras_file.read_text()
    runs.cameras_file.write_text(before + "# edited by hand\n")
    with pytest.raises(SupervisorError, match="changed since run cal-1 started"):
        runs.install("cal-1")
    assert runs.cameras_file.read_text() == before + "# edited by hand\n"
    assert not list(tmp_path.glob("cameras.yaml.*.bak"))
