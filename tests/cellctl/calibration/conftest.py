"""Rendered board scenes with known truth for the calibration commands.

The true cameras differ from the nominal ``config/cameras.yaml`` by a typical
calibration error (focal ±0.4 %, principal point 2-3 px, rig 0.3°/2 mm,
hand-eye 0.2°/0.9 mm); the nominal file is what the commands start from.
Images are the cell's 640 × 480 and few, so the suite stays quick.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from cellctl.calibration.board import BoardConfig
from cellctl.config.cameras import load_cameras
from sim_backends.scene.board import boards_lying_on_plane, random_board_poses, random_hand_poses, render_board
from sim_backends.scene.camera import RenderCamera

REPO = Path(__file__).resolve().parents[3]
NOMINAL = REPO / "config" / "cameras.yaml"
BOARD = {"type": "charuco", "squares_x": 7, "squares_y": 5, "square_mm": 40.0, "marker_mm": 30.0,
         "dictionary": "DICT_5X5_100"}


def _small_motion(rot_deg, trans_mm) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.radians(np.asarray(rot_deg, float)).reshape(3, 1))[0]
    T[:3, 3] = trans_mm
    return T


@dataclass
class Truth:
    K_left: np.ndarray
    K_right: np.ndarray
    dist_left: np.ndarray
    dist_right: np.ndarray
    T_hand_left: np.ndarray
    T_hand_right: np.ndarray
    T_base_board: np.ndarray

    @property
    def T_L_R(self) -> np.ndarray:
        return np.linalg.inv(self.T_hand_left) @ self.T_hand_right

    def cameras_data(self, nominal: dict) -> dict:
        """The true cameras as a cameras.yaml mapping."""
        data = json.loads(json.dumps(nominal))
        for side, K, dist, T in (("left", self.K_left, self.dist_left, self.T_hand_left),
                                 ("right", self.K_right, self.dist_right, self.T_hand_right)):
            data[side].update(K=K.tolist(), dist=dist.tolist(), T_hand_cam=T.tolist())
        return data


def make_truth() -> Truth:
    cams = load_cameras(NOMINAL)
    K_left, K_right = cams.left.K_array.copy(), cams.right.K_array.copy()
    K_left[0, 0] *= 1.004
    K_left[1, 1] *= 1.003
    K_left[:2, 2] += (2.5, -2.0)
    K_right[0, 0] *= 0.996
    K_right[1, 1] *= 0.9965
    K_right[:2, 2] += (-2.0, 3.0)
    hand_error = _small_motion([0.15, -0.1, 0.1], [0.6, -0.5, 0.4])
    rig_error = _small_motion([0.2, -0.15, 0.2], [1.5, -1.0, 1.2])
    T_hand_left = hand_error @ cams.left.T_hand_cam_array
    T_hand_right = T_hand_left @ (np.linalg.inv(cams.left.T_hand_cam_array) @ cams.right.T_hand_cam_array) @ rig_error
    T_base_board = np.eye(4)
    T_base_board[:3, :3] = np.diag([1.0, -1.0, -1.0])    # lying face up: board z into the belt
    T_base_board[:3, 3] = (-840.0, 100.0, -170.0)
    return Truth(K_left, K_right, cams.left.dist_array * 1.1, cams.right.dist_array * 0.9,
                 T_hand_left, T_hand_right, T_base_board)


def render_cameras(truth: Truth) -> tuple[RenderCamera, RenderCamera]:
    return (RenderCamera(truth.K_left, truth.dist_left, 640, 480, np.eye(4), "left"),
            RenderCamera(truth.K_right, truth.dist_right, 640, 480, np.eye(4), "right"))


def board_config() -> BoardConfig:
    return BoardConfig.model_validate(BOARD)


def write_stereo_scene(folder: Path, truth: Truth, count: int, seed: int = 3) -> Path:
    """``count`` pairs of the board moving in front of the pair; returns the pairs file."""
    board = board_config().cv_board
    left, right = render_cameras(truth)
    right = right.with_pose(truth.T_L_R)
    lines = []
    for i, T in enumerate(random_board_poses([left, right], board, count, distance_mm=(450, 800), seed=seed)):
        for cam, name in ((left, f"s{i:02d}L.png"), (right, f"s{i:02d}R.png")):
            cv2.imwrite(str(folder / name), render_board(cam, board, T, seed=seed * 1000 + 2 * i + (cam is right)))
        lines.append(json.dumps({"left": f"s{i:02d}L.png", "right": f"s{i:02d}R.png"}))
    path = folder / "stereo_pairs.jsonl"
    path.write_text("\n".join(lines) + "\n")
    return path


def write_hand_eye_scene(folder: Path, truth: Truth, count: int, seed: int = 4,
                         T_flange_hand: np.ndarray | None = None) -> Path:
    """``count`` pairs from a moving hand over the fixed board; T_base_flange per line."""
    board = board_config().cv_board
    left, right = render_cameras(truth)
    T_flange_hand = np.eye(4) if T_flange_hand is None else T_flange_hand
    hands = random_hand_poses([left, right], [truth.T_hand_left, truth.T_hand_right], board,
                              truth.T_base_board, count, seed=seed)
    lines = []
    for i, T_base_hand in enumerate(hands):
        for cam, T_hand_cam, name in ((left, truth.T_hand_left, f"h{i:02d}L.png"),
                                      (right, truth.T_hand_right, f"h{i:02d}R.png")):
            image = render_board(cam.with_pose(T_base_hand @ T_hand_cam), board, truth.T_base_board,
                                 seed=seed * 1000 + 2 * i + (cam is right))
            cv2.imwrite(str(folder / name), image)
        T_base_flange = T_base_hand @ np.linalg.inv(T_flange_hand)
        lines.append(json.dumps({"left": f"h{i:02d}L.png", "right": f"h{i:02d}R.png",
                                 "T_base_flange": T_base_flange.tolist()}))
    path = folder / "hand_eye_pairs.jsonl"
    path.write_text("\n".join(lines) + "\n")
    return path


@dataclass
class Scene:
    folder: Path
    truth: Truth
    board: Path
    nominal: Path
    stereo_pairs: Path
    hand_eye_pairs: Path
    true_cameras: Path


@pytest.fixture(scope="session")
def scene(tmp_path_factory) -> Scene:
    folder = tmp_path_factory.mktemp("calibration_scene")
    truth = make_truth()
    board = folder / "board.yaml"
    board.write_text(yaml.safe_dump(BOARD))
    nominal = yaml.safe_load(NOMINAL.read_text())
    true_cameras = folder / "true_cameras.yaml"
    true_cameras.write_text(yaml.safe_dump(truth.cameras_data(nominal)))
    return Scene(folder, truth, board, NOMINAL, write_stereo_scene(folder, truth, 10),
                 write_hand_eye_scene(folder, truth, 6), true_cameras)


@dataclass
class ModelTruth:
    K: np.ndarray
    dist: np.ndarray
    belt_distance_mm: float
    axis_tilt_deg: float


def write_model_scene(folder: Path, held: int = 9, on_belt: int = 3, board_thickness_mm: float = 3.0,
                      seed: int = 5) -> tuple[Path, ModelTruth]:
    """The entry camera: ``held`` views of the board at varied tilts, ``on_belt`` of it lying on the
    belt (its face ``board_thickness_mm`` above it); the camera is 0.4 deg off level."""
    nominal = load_cameras(NOMINAL).model
    K = nominal.K_array.copy()
    K[0, 0] *= 1.003
    K[1, 1] *= 1.0025
    K[:2, 2] += (2.0, -1.5)
    truth = ModelTruth(K, nominal.dist_array * 1.1, nominal.belt_distance_mm + 4.0, 0.4)
    camera = RenderCamera(truth.K, truth.dist, nominal.width, nominal.height, np.eye(4), "model")
    board = board_config().cv_board
    poses = random_board_poses([camera], board, held, distance_mm=(380.0, 700.0), seed=seed)
    # The belt plane in the camera frame: its normal tilted 0.4 deg about x.
    T_cam_belt = _small_motion([truth.axis_tilt_deg, 0.0, 0.0], [0, 0, 0])
    T_cam_belt[:3, 3] = T_cam_belt[:3, 2] * truth.belt_distance_mm
    poses += boards_lying_on_plane(board, T_cam_belt, on_belt, thickness_mm=board_thickness_mm, seed=seed)
    lines = []
    for i, T in enumerate(poses):
        name = f"m{i:02d}.png"
        cv2.imwrite(str(folder / name), render_board(camera, board, T, supersample=2, seed=seed * 100 + i))
        lines.append(json.dumps({"image": name, "on_belt": i >= held}))
    path = folder / "model_images.jsonl"
    path.write_text("\n".join(lines) + "\n")
    return path, truth
