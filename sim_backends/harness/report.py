"""The plant's ground truth for a run's report: Σ_M of an item in the world, plant boxes."""

from __future__ import annotations

import math
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from cellctl.errors import CellError

PAD_HEADING_AT_ZERO_DEG = 180.0  # pads 1→2 point along −x_H; x_H = world x at θ = 0


class TruthGeometry:
    """Where Σ_M of an item really is (world frame), from the plant's truth."""

    def __init__(self, config, seed: int) -> None:
        from sim_backends.camera_server import CellGeometry, model_camera_pose
        from sim_backends.scene import RenderCamera, benchmark_items

        calibration = config.camera_calibration()
        self.model_cam = RenderCamera.from_config(
            calibration.model, model_camera_pose(calibration.model.belt_distance_mm, CellGeometry()))
        self.cloths = benchmark_items(seed=seed)

    def model_origin_at_grab(self, model_path: str, cloth: int, item: dict[str, Any]) -> tuple[float, float, float]:
        """(x, y, heading of x_M) of Σ_M at the grab, world frame (mm, degrees)."""
        from cellctl.vision.photomodel import PhotoModel
        from sim_backends.scene import PlacedItem
        from sim_backends.scene.truth import model_frame_in_world

        view = item["model_view"]
        at_photo = PlacedItem(self.cloths[cloth], x_mm=view["x_mm"], y_mm=view["y_mm"], theta_deg=view["theta_deg"])
        x, y, theta = item["grab"]["item_mm_deg"]
        at_grab = PlacedItem(self.cloths[cloth], x_mm=x, y_mm=y, theta_deg=theta)
        origin_px = PhotoModel.load(model_path).origin_px
        T_world_M = model_frame_in_world(self.model_cam, origin_px, at_photo)
        T_item_M = np.linalg.inv(at_photo.T_world_item) @ T_world_M
        T = at_grab.T_world_item @ T_item_M
        return float(T[0, 3]), float(T[1, 3]), math.degrees(math.atan2(T[1, 0], T[0, 0]))


def wrap_half(angle: float) -> float:
    return (angle + 90.0) % 180.0 - 90.0


def wrap_deg(angle: float) -> float:
    return (angle + 180.0) % 360.0 - 180.0


def plant_box_index(box, centres: list[tuple[float, float, float]]) -> int | None:
    """The plant's box under a configured box (nearest opening centre within 50 mm)."""
    best = min(range(len(centres)), key=lambda i: math.hypot(centres[i][0] - box.x_mm, centres[i][1] - box.y_mm))
    cx, cy, _ = centres[best]
    return best if math.hypot(cx - box.x_mm, cy - box.y_mm) <= 50.0 else None


def iso_s(text: str | None) -> float | None:
    return datetime.fromisoformat(text).timestamp() if text else None


#: The ledger states an item ends in.
FINAL = ("placed", "rejected", "needs_attention")
# Which step an item is in when no step is open (cellctl.ledger.lifecycle.STEP_OF_STATE).
STEP_OF_STATE = {"arrived": "model", "modelled": "index", "at_pick": "recognize", "recognized": "recognize",
                 "picking": "pick", "held": "place", "placing": "place"}


def read_ledger(path: Path) -> list[Any]:
    """The ledger's items (arrival order), read-only; empty while the file is not there yet."""
    from cellctl.ledger import Ledger

    if not path.exists():
        return []
    try:
        with Ledger.open(path, readonly=True) as ledger:
            return ledger.items()
    except CellError:
        return []  # being created by a starting daemon


def current_item(records: list[Any]) -> tuple[str | None, str]:
    """(item id, cycle step) of the item the cycle works on; (None, "arrival") between items
    (the cycle runs the belt until the next item blocks the model station's photo-eye)."""
    for record in reversed(records):
        state = record.state.value
        if state not in FINAL:
            return record.item_id, record.current_step or STEP_OF_STATE.get(state, state)
    return None, "arrival"
