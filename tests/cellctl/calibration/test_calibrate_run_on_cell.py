"""``cellctl calibrate run`` against ``cellctl sim up`` with a calibration error injected:
the daemon moves the arm over the board on the belt, and the file it installs lies near
the simulated cell's true cameras (far nearer than the nominal file it started from);
the old file is kept and the install is audited."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from cellctl.calibration.geometry import invert, rotation_angle_deg
from cellctl.config.cameras import CamerasConfig, load_cameras
from sim_backends.harness.configs import absolute_encoder_cell

REPO = Path(__file__).resolve().parents[3]
BOARD = {"type": "charuco", "squares_x": 9, "squares_y": 7, "square_mm": 30.0, "marker_mm": 22.0,
         "dictionary": "DICT_5X5_100"}
# Fast plant, few poses: the CI budget (the moves run at manual speed in plant time).
SPEED = 2.0
POSES = 8


def errors(truth: CamerasConfig, cams: CamerasConfig) -> dict:
    """The worst focal (%) and principal point (px) error of both cameras, the rig's and the
    left camera's pose on the hand (° and mm), against ``truth``."""
    focal, centre = [], []
    for side in ("left", "right"):
        t, c = getattr(truth, side).K_array, getattr(cams, side).K_array
        focal += list(np.abs(np.diag(c)[:2] / np.diag(t)[:2] - 1) * 100)
        centre += list(np.abs(c[:2, 2] - t[:2, 2]))

    def pose(T_true, T):
        return rotation_angle_deg((invert(T_true) @ T)[:3, :3]), float(np.linalg.norm(T[:3, 3] - T_true[:3, 3]))

    rig = pose(invert(truth.left.T_hand_cam_array) @ truth.right.T_hand_cam_array,
               invert(cams.left.T_hand_cam_array) @ cams.right.T_hand_cam_array)
    hand = pose(truth.left.T_hand_cam_array, cams.left.T_hand_cam_array)
    return {"focal_pct": max(focal), "pp_px": max(centre), "rig_deg": rig[0], "rig_mm": rig[1],
            "hand_deg": hand[0], "hand_mm": hand[1]}


class SimUp:
    """`cellctl sim up` in a subprocess (the day test's way) and the operator's commands."""

    def __init__(self, folder: Path, config: Path, *extra: str) -> None:
        self.log = open(folder.parent / "sim-up.stderr", "wb")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "cellctl", "sim", "up", "--config", str(config), "--speed", str(SPEED),
             "--state-dir", str(folder), "--json", *extra],
            cwd=REPO, stdout=subprocess.PIPE, stderr=self.log, stdin=subprocess.DEVNULL)
        box: dict[str, bytes] = {}
        reader = threading.Thread(target=lambda: box.setdefault("line", self.process.stdout.readline()), daemon=True)
        reader.start()
        reader.join(240.0)
        assert box.get("line"), f"no JSON line from sim up; see {self.log.name}"
        self.up = json.loads(box["line"])
        self.env = {**os.environ, "CELLCTL_SOCKET": self.up["socket"]}

    def cli(self, *args: str, timeout_s: float = 900.0) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "cellctl", *args], cwd=REPO, env=self.env, capture_output=True,
                              text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)

    def ok(self, *args: str, timeout_s: float = 900.0) -> str:
        result = self.cli(*args, timeout_s=timeout_s)
        assert result.returncode == 0, f"cellctl {' '.join(args)}: rc {result.returncode}\n{result.stdout}{result.stderr}"
        return result.stdout

    def frames(self, path: str, body: dict | None = None):
        request = urllib.request.Request(self.up["cameras"] + path, data=None if body is None else json.dumps(body).encode(),
                                         headers={"Content-Type": "application/json"},
                                         method="GET" if body is None else "POST")
        with urllib.request.urlopen(request, timeout=30.0) as reply:
            return json.loads(reply.read())

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(90.0)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(30.0)
        self.process.stdout.close()
        self.log.close()


@pytest.mark.slow
def test_calibrate_run_on_sim_up_finds_the_true_cameras(tmp_path):
    config = absolute_encoder_cell(tmp_path, REPO / "config")
    board = tmp_path / "board.yaml"
    board.write_text(json.dumps(BOARD))
    cell = SimUp(tmp_path / "state", config, "--camera-error", "realistic")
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
