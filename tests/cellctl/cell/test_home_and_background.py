"""The home posture the cell checks at start-up, and the empty-belt background
the photo models are cut against (never a photo with an item in it)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cellctl.cell.arm import DEFAULT_OBSERVATION_JOINTS_DEG
from cellctl.cell.controller import CellController
from cellctl.cell.manual import DryRunMotion, home_posture_deg
from cellctl.config.cell import CycleConfig
from cellctl.config.loader import load_yaml
from cellctl.errors import ConfigError, SupervisorError
from cellctl.kinematics.ik import Pa10Kinematics
from cellctl.motion.workspace import Workspace

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture(scope="module")
def workspace():
    return Workspace(Pa10Kinematics())


def test_the_default_home_posture_is_the_observation_posture_and_inside_the_safe_volume(workspace):
    posture = home_posture_deg(CycleConfig(), workspace.kin, workspace)
    assert posture == tuple(DEFAULT_OBSERVATION_JOINTS_DEG)
    assert workspace.violations(np.radians(posture)) == []
    taught = (10.0, -26.0, 0.0, -66.0, -180.0, 87.0, 0.0)
    assert home_posture_deg(CycleConfig(observation_joints_deg=taught), workspace.kin, workspace) == taught


def test_a_home_posture_outside_the_safe_volume_is_a_config_error_naming_the_key(workspace):
    with pytest.raises(ConfigError, match=r"cycle.home_joints_deg: the home posture is not in the safe range: "
                                          r"flange at \(0.0, 0.0, 1345.0\) mm leaves the safe volume"):
        home_posture_deg(CycleConfig(home_joints_deg=(0, 0, 0, 0, 0, 0, 0)), workspace.kin, workspace)
    with pytest.raises(ConfigError, match=r"cycle.home_joints_deg: joint S2 at 120 deg is outside its limits"):
        home_posture_deg(CycleConfig(home_joints_deg=(0, 120, 0, 0, 0, 0, 0)), workspace.kin, workspace)


def test_a_dry_run_homes_into_the_home_posture():
    motion = DryRunMotion(("S1", "S2"), home_posture_deg=(5.0, -20.0))
    results = []
    motion.home(None, lambda ok, reason: results.append(ok))
    assert results == [True] and motion.status()["joints_deg"] == {"S1": 5.0, "S2": -20.0}


class ModelStation:
    """The conveyor's photo-eyes and the model camera, in memory."""

    def __init__(self, occupied: bool) -> None:
        self.occupied = occupied
        self.grabs = 0
        self.conveyor = SimpleNamespace(photo_eyes=lambda: {"model_station": self.occupied})
        self.model_camera = SimpleNamespace(grab=self._grab)

    def _grab(self):
        self.grabs += 1
        return np.full((48, 64, 3), 100 + 50 * self.occupied, dtype=np.uint8)


def _background(tmp_path: Path, station: ModelStation):
    cell = CellController(None, None, cycle=False, photo_dir=tmp_path)
    cell.devices = station
    return cell._belt_background()


def test_an_item_in_the_beam_without_a_saved_background_refuses_the_start(tmp_path):
    station = ModelStation(occupied=True)
    with pytest.raises(SupervisorError, match="an item lies in the model_station photo-eye beam under the model "
                                              "camera and no empty-belt background is saved"):
        _background(tmp_path, station)
    assert station.grabs == 0 and not (tmp_path / "background.png").exists()


def test_the_empty_belt_is_saved_and_used_when_an_item_lies_there_later(tmp_path):
    empty = _background(tmp_path, ModelStation(occupied=False))
    assert (tmp_path / "background.png").is_file()
    station = ModelStation(occupied=True)
    again = _background(tmp_path, station)
    assert station.grabs == 0 and np.array_equal(np.asarray(again), np.asarray(empty))


def test_the_stock_simulated_cell_starts_with_the_model_station_empty():
    data = load_yaml(REPO / "config" / "cell.sim.yaml")
    station_y = data["cycle"]["model_station_y_mm"]
    eye_window_mm = 140.0  # the largest cloth's half extent along the belt, and a margin
    assert all(abs(item["y_mm"] - station_y) > eye_window_mm for item in data["sim"]["items"])
