"""The frame server and its client: camera poses from the plant, one plant
instant per pair, faults, and reconnection after a server restart."""

from __future__ import annotations

import json
import urllib.error
import urllib.request
from pathlib import Path

import numpy as np
import pytest

from cellctl.config.cameras import load_cameras
from cellctl.errors import DeviceFaultError, NotConnectedError
from drivers.camera import BlackFrameError, FrozenFrameError, StereoPair
from sim_backends.camera import SimCamera
from sim_backends.camera_server import CellGeometry, FrameRenderer, FrameServer, start_camera_server
from sim_backends.clock import SimClock
from sim_backends.config import OBSERVATION_JOINTS_DEG
from sim_backends.plant import Plant
from sim_backends.plant.arm import Arm
from sim_backends.plant.items import Items
from sim_backends.scene import RenderCamera, benchmark_items

REPO = Path(__file__).resolve().parents[2]
CALIBRATION = load_cameras(REPO / "config" / "cameras.yaml")
T_FLANGE_HAND = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 100.0], [0, 0, 0, 1]])


def sim_camera(name: str, url: str, **options) -> SimCamera:
    """A simulated grab is a render: leave room for a loaded 2-core machine."""
    return SimCamera(name, url, **{"timeout_s": 5.0, **options})


@pytest.fixture
def plant():
    with Plant(SimClock(speed=1.0)) as running:
        running.add("items", Items())
        yield running


@pytest.fixture
def server(plant):
    service = start_camera_server(plant, CALIBRATION, T_flange_hand=T_FLANGE_HAND)
    try:
        yield service
    finally:
        service.close()


def project(renderer: FrameRenderer, name: str, point_world, T_world_hand=None) -> np.ndarray:
    _, _, hand, _ = renderer._snapshot()
    cfg, T_world_cam = renderer.camera_pose(name, hand if T_world_hand is None else T_world_hand)
    return RenderCamera.from_config(cfg, T_world_cam).project(np.array([point_world], float))[0]


# -- camera poses -------------------------------------------------------------------
def test_the_model_camera_looks_straight_down_at_the_model_station(plant):
    renderer = FrameRenderer(plant, CALIBRATION)
    geometry = CellGeometry()
    top = (geometry.belt_centre_x_mm, geometry.model_station_y_mm, geometry.belt_z_mm)
    centre = project(renderer, "model", top)
    K = CALIBRATION.model.K_array
    assert np.allclose(centre, K[:2, 2], atol=1e-6)
    # image u runs along world +x, v along world -y
    du = project(renderer, "model", (top[0] + 50, top[1], top[2])) - centre
    dv = project(renderer, "model", (top[0], top[1] + 50, top[2])) - centre
    assert du[0] > 40 and abs(du[1]) < 1 and dv[1] < -40 and abs(dv[0]) < 1


@pytest.mark.parametrize("with_arm", [False, True])
def test_both_hand_cameras_aim_at_the_cloth_under_the_hand(plant, with_arm):
    if with_arm:  # the flange pose of the arm plant · T_flange_hand · T_hand_cam
        plant.add("arm", Arm(initial_rad=np.radians(OBSERVATION_JOINTS_DEG)))
    renderer = FrameRenderer(plant, CALIBRATION, T_flange_hand=T_FLANGE_HAND)
    geometry = CellGeometry()
    # The toed-in optical axes meet 685 mm below the hand, on the cloth's top surface.
    cloth_top = (geometry.belt_centre_x_mm, geometry.pick_station_y_mm, geometry.belt_z_mm + geometry.nominal_item_thickness_mm)
    for name in ("left", "right"):
        K = getattr(CALIBRATION, name).K_array
        assert np.allclose(project(renderer, name, cloth_top), K[:2, 2], atol=0.5), name


def test_the_hand_cameras_follow_the_arm(plant):
    arm = plant.add("arm", Arm(initial_rad=np.radians(OBSERVATION_JOINTS_DEG)))
    renderer = FrameRenderer(plant, CALIBRATION, T_flange_hand=T_FLANGE_HAND)
    before = renderer._snapshot()[2]
    with plant.lock:
        arm.position_rad[0] += 0.1  # turn S1
    after = renderer._snapshot()[2]
    assert not np.allclose(before, after)
    assert np.allclose(after, arm.flange_pose_world() @ T_FLANGE_HAND)


def test_only_items_on_the_belt_are_rendered(plant):
    cloths = benchmark_items()
    on_belt = plant.items.load(cloths[0], x_mm=-700, y_mm=0)
    held = plant.items.load(cloths[1], x_mm=-700, y_mm=-300)
    held.set_state("held")
    placed = FrameRenderer(plant, CALIBRATION)._snapshot()[1]
    assert [p.item for p in placed] == [on_belt.scene_item]


# -- frames over HTTP -------------------------------------------------------------------
def test_an_item_at_the_pick_station_changes_the_hand_image(plant, server):
    with sim_camera("left", server.url) as camera:
        empty = camera.grab().image.astype(float)
        plant.items.load(benchmark_items()[3], x_mm=-700, y_mm=0)
        loaded = camera.grab().image.astype(float)
    centre = (slice(200, 280), slice(280, 360))
    assert np.abs(loaded[centre] - empty[centre]).mean() > 20  # the cloth covers the centre
    corner = (slice(0, 40), slice(0, 40))
    assert np.abs(loaded[corner] - empty[corner]).mean() < 10  # only sensor noise out there


def test_a_pair_is_rendered_at_one_plant_instant(plant, server):
    with StereoPair(sim_camera("left", server.url), sim_camera("right", server.url)) as pair:
        a = pair.grab_pair()
        b = pair.grab_pair()
    assert a[0].timestamp_s == a[1].timestamp_s and b[0].timestamp_s == b[1].timestamp_s
    assert b[0].timestamp_s > a[0].timestamp_s  # plant time moved on between pairs
    assert a[0].exposure_s == CellGeometry().exposure_s


def test_black_and_frozen_faults_reach_the_driver_as_frame_faults(plant, server):
    with sim_camera("left", server.url) as left, sim_camera("right", server.url) as right:
        left.grab()
        plant.faults.inject("camera_black", target="left")
        with pytest.raises(BlackFrameError, match="black frame"):
            left.grab()
        assert right.grab().ok  # the fault has a target
        plant.faults.clear("camera_black")
        assert left.grab().ok
        plant.faults.inject("camera_frozen", target="left")
        with pytest.raises(FrozenFrameError, match="repeats the previous frame") as caught:
            left.grab()
        assert caught.value.frame.sequence == left.last_frame.sequence
        plant.faults.clear()
        assert left.grab().ok


def post_fault(url: str, body) -> tuple[int, dict]:
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    request = urllib.request.Request(url + "/faults", data=data, method="POST")
    try:
        with urllib.request.urlopen(request, timeout=5) as reply:
            return reply.status, json.loads(reply.read())
    except urllib.error.HTTPError as err:
        with err:
            return err.code, json.loads(err.read())


def test_faults_posted_at_run_time_expire_after_their_plant_duration(plant, server):
    status, reply = post_fault(server.url, {"kind": "camera_black", "target": "right", "duration_s": 0.3})
    assert status == 200 and reply["active"][0]["params"] == {"target": "right"}
    with sim_camera("right", server.url, bad_frame="flag") as camera:
        assert camera.grab().black
        plant.clock.sleep(0.35)
        assert not camera.grab().black


@pytest.mark.parametrize(
    "body, match",
    [({"kind": "gremlins"}, "unknown fault kind 'gremlins'"), (b"{not json", "not a JSON object"),
     ({"kind": "camera_black", "duration_s": -1}, "duration_s must be a positive")],
)
def test_bad_fault_requests_are_refused_with_a_reason(server, body, match):
    status, reply = post_fault(server.url, body)
    assert status == 400 and match in reply["error"]


def test_an_unknown_camera_is_a_device_fault(server):
    with pytest.raises(DeviceFaultError, match="has no camera 'top'"):
        sim_camera("top", server.url).connect()


def test_the_client_reconnects_when_the_server_comes_back_on_its_port(plant):
    first = start_camera_server(plant, CALIBRATION)
    port = first.port
    camera = sim_camera("model", first.url).connect()
    try:
        assert camera.grab().ok
        first.close()
        with pytest.raises(NotConnectedError, match="not reachable"):
            camera.grab()
        assert not camera.connected
        with start_camera_server(plant, CALIBRATION, port=port):
            frame = camera.grab()
        assert frame.ok and camera.reconnects == 1
    finally:
        camera.close()


def test_the_server_binds_to_loopback_only(plant):
    with pytest.raises(ValueError, match="127.0.0.1 only"):
        FrameServer(FrameRenderer(plant, CALIBRATION), host="0.0.0.0")


def test_a_longer_exposure_brightens_the_simulated_image(server):
    with sim_camera("left", server.url) as camera:
        nominal = camera.grab()
        camera.set_exposure(2 * nominal.exposure_s)
        longer = camera.grab()
    assert longer.exposure_s == pytest.approx(2 * nominal.exposure_s)
    assert longer.image.mean() > 1.5 * nominal.image.mean()


def test_each_camera_of_a_pair_keeps_its_own_exposure(server):
    left, right = sim_camera("left", server.url), sim_camera("right", server.url)
    with StereoPair(left, right) as pair:
        right.set_exposure(0.002)
        a, b = pair.grab_pair()
    assert a.exposure_s == CellGeometry().exposure_s and b.exposure_s == pytest.approx(0.002)
    assert b.image.mean() < a.image.mean()
