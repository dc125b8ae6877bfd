"""``cellctl calibrate run`` against ``cellctl sim up`` with a calibration error injected:
the daemon moves the arm over the board on the belt, and the file it installs lies near
the simulated cell's true cameras (far nearer than the nominal file it started from);
the old file is kept and the install is audited."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cellctl.calibration.report import calibration_errors as errors
from cellctl.config.cameras import CamerasConfig, load_cameras
from sim_backends.harness.configs import absolute_encoder_cell
from sim_backends.harness.up_session import UpSession

REPO = Path(__file__).resolve().parents[3]
BOARD = {"type": "charuco", "squares_x": 9, "squares_y": 7, "square_mm": 30.0, "marker_mm": 22.0,
         "dictionary": "DICT_5X5_100"}
# Few poses and the plant at K = 2, for the CI budget (bench/calibration_on_cell.py has the full figures).
SPEED = 2.0
POSES = 8


@pytest.mark.slow
def test_calibrate_run_on_sim_up_finds_the_true_cameras(tmp_path):
    config = absolute_encoder_cell(tmp_path, REPO / "config")
    board = tmp_path / "board.yaml"
    board.write_text(json.dumps(BOARD))
    cell = UpSession(tmp_path / "state", "--config", str(config), "--speed", str(SPEED), "--camera-error",
                     "realistic", cwd=REPO)
    try:
        cameras_file = tmp_path / "state" / "cameras.yaml"    # sim up's own copy
        nominal = load_cameras(cameras_file)
        truth = CamerasConfig.model_validate(cell.frames("/truth/cameras"))
        before = errors(truth, nominal)
        assert before["focal_pct"] > 0.05 and before["hand_mm"] > 0.1   # there is an error to find
        # The board on the belt under the pick station; refused outside Maintenance/Manual.
        cell.frames("/board", {**BOARD, "x_mm": -700.0, "y_mm": 0.0, "yaw_deg": 5.0})
        refused = cell.cli("calibrate", "run", "--board", str(board), "--board-xyz=-700,0,-180", "--yes")
        assert refused.returncode == 1 and "refused in unit mode Production" in refused.stderr, refused.stderr
        cell.ok("mode", "maintenance")
        cell.ok("home", "--all", "--timeout", "300")
        result = cell.cli("calibrate", "run", "--board", str(board), "--board-xyz=-700,0,-180",
                          "--poses", str(POSES), "--yes", "--json")
        assert result.returncode == 0, result.stdout + result.stderr
        # Progress per pose came while it ran (stderr: the human report beside --json).
        for number in range(1, POSES + 1):
            assert f"pose {number}/{POSES}" in result.stderr
        report = json.loads(result.stdout.strip().splitlines()[-1])
        assert report["state"] == "installed" and report["result"]["pairs_used"] >= POSES - 1
        installed = report["installed"]
        assert load_cameras(installed["backup"]) == nominal
        after = errors(truth, load_cameras(cameras_file))
        assert after["focal_pct"] < 0.15 and after["pp_px"] < 1.5, (before, after)
        assert after["rig_deg"] < 0.15 and after["rig_mm"] < 0.8, (before, after)
        assert after["hand_deg"] < 0.1 and after["hand_mm"] < 0.6, (before, after)
        assert after["rig_mm"] < before["rig_mm"] and after["focal_pct"] < before["focal_pct"]
        # The install is audited with the files and the change.
        audit = [json.loads(line) for line in Path(cell.up["logs"]["audit"]).read_text().splitlines()]
        accepted = [r for r in audit if r.get("outcome") == "accepted"
                    and (r.get("command") or {}).get("cmd") == "calibrate_install"]
        assert accepted and accepted[-1]["command"]["installed"]["backup"] == installed["backup"]
        # A second install of the same run is refused.
        again = cell.cli("calibrate", "install", report["run"])
        assert again.returncode != 0 and "already installed" in again.stderr
    finally:
        cell.close()
