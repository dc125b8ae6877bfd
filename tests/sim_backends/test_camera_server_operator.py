"""The frame server's operator actions and the plant's safety counters in /truth."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from cellctl.config.cameras import load_cameras
from sim_backends.camera_server import TRUTH_EVENTS, FrameRenderer, FrameServer
from sim_backends.config import OBSERVATION_JOINTS_DEG
from sim_backends.plant import Plant
from sim_backends.plant.arm import MODE_POSITION, Arm
from sim_backends.plant.items import Items

REPO = Path(__file__).resolve().parents[2]
CALIBRATION = load_cameras(REPO / "config" / "cameras.yaml")


@pytest.fixture
def cell():
    plant = Plant()  # stepped by the test (advance_to), no plant thread
    plant.add("items", Items())
    arm = plant.add("arm", Arm(initial_rad=np.radians(OBSERVATION_JOINTS_DEG)))
    arm.mode[:] = MODE_POSITION
    arm.following_window_rad[:] = 100.0
    with FrameServer(FrameRenderer(plant, CALIBRATION)) as server:
        yield plant, server.url


def call(url: str, method: str = "GET") -> tuple[int, dict]:
    try:
        with urllib.request.urlopen(urllib.request.Request(url, method=method), timeout=10) as reply:
            return reply.status, json.loads(reply.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def test_delete_takes_an_item_away_and_truth_keeps_it_with_its_history(cell):
    plant, url = cell
    kept = plant.items.load(SimpleNamespace(size_mm=150.0, thickness_mm=10.0), item_id="kept")
    taken = plant.items.load(SimpleNamespace(size_mm=150.0, thickness_mm=10.0), y_mm=-1200.0, item_id="taken")
    status, reply = call(url + "/items/taken", "DELETE")
    assert status == 200
    assert (reply["id"], reply["state"], reply["previous_state"]) == ("taken", "removed_by_operator", "on_belt")
    status, truth = call(url + "/truth")
    states = {entry["id"]: (entry["state"], entry["history"]) for entry in truth["items"]}
    assert states == {"kept": ("on_belt", ["on_belt"]),
                      "taken": ("removed_by_operator", ["on_belt", "removed_by_operator"])}
    assert taken.state == "removed_by_operator" and kept.state == "on_belt"


def test_delete_of_an_unknown_item_is_a_404_with_a_json_error(cell):
    _, url = cell
    status, reply = call(url + "/items/nobody", "DELETE")
    assert status == 404 and "nobody" in reply["error"]


def test_truth_reports_both_safety_counters_and_the_last_events(cell):
    plant, url = cell
    _, truth = call(url + "/truth")
    assert truth["safety"] == {"motion_while_estop_open": 0, "position_outside_safe_volume": 0, "events": []}
    arm = plant.arm
    with plant.lock:
        plant.safety.estop_healthy = False
        for k in range(TRUTH_EVENTS + 5):  # more moves with the E-stop open than /truth lists
            arm.set_target(6, float(arm.target_rad[6] + 0.001), 0.004, plant)
        plant.safety.estop_healthy = True
        arm.set_target(1, float(arm.target_rad[1] + 2.0), 0.004, plant)  # S2 far over: the arm folds down
    plant.advance_to(0.05)
    _, truth = call(url + "/truth")
    safety = truth["safety"]
    assert safety["motion_while_estop_open"] == truth["motion_while_estop_open"] == TRUTH_EVENTS + 5
    assert safety["position_outside_safe_volume"] == 1
    assert len(safety["events"]) == TRUTH_EVENTS
    assert safety["events"][-1] == plant.safety_counters.events[-1] and "commanded" in safety["events"][-1]
