"""The renderer: geometry against cv2.projectPoints, stereo, light, noise, glints."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sim_backends.scene import Item, Lighting, PlacedItem, Scene, render
from sim_backends.scene.world import BELT_CENTRE_X_MM, MODEL_STATION_Y_MM, PICK_STATION_Y_MM

from .conftest import MARKERS_MM, marker_item, nominal_view


def _dark_blob_centroids(img: np.ndarray, min_area: int = 20) -> np.ndarray:
    grey = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY).astype(np.float32)
    dark = (grey < 0.5 * np.percentile(grey, 99)).astype(np.uint8)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(dark)
    found = []
    background = np.percentile(grey, 99)
    for label in range(1, count):
        area = stats[label, cv2.CC_STAT_AREA]
        if not min_area <= area <= 2000:
            continue
        x, y, w, h = stats[label, :4]
        # Darkness-weighted centroid over a slightly larger box (edges are anti-aliased).
        box = grey[max(y - 2, 0):y + h + 2, max(x - 2, 0):x + w + 2]
        weight = np.clip(background - box, 0, None)
        vv, uu = np.mgrid[max(y - 2, 0):y + h + 2, max(x - 2, 0):x + w + 2]
        found.append([(weight * uu).sum() / weight.sum(), (weight * vv).sum() / weight.sum()])
    return np.array(found)


def _match(expected: np.ndarray, found: np.ndarray) -> np.ndarray:
    assert len(found) >= len(expected)
    distances = np.linalg.norm(expected[:, None, :] - found[None, :, :], axis=2)
    return found[distances.argmin(axis=1)]


def _marker_world(placed: PlacedItem) -> np.ndarray:
    t = placed.item.thickness_mm
    local = np.column_stack([MARKERS_MM, np.full(len(MARKERS_MM), t), np.ones(len(MARKERS_MM))])
    return (local @ placed.T_world_item.T)[:, :3]


def test_markers_land_where_projectpoints_says_in_the_model_camera(model_cam):
    placed = PlacedItem(marker_item(15.0), x_mm=BELT_CENTRE_X_MM + 60, y_mm=MODEL_STATION_Y_MM - 80, theta_deg=33)
    img = render(model_cam, Scene([placed], glints=False), noise=False)
    expected = model_cam.project(_marker_world(placed))
    found = _match(expected, _dark_blob_centroids(img))
    assert np.abs(found - expected).max() < 0.3


@pytest.mark.parametrize("tilt", [(0.0, 0.0), (1.0, -0.7)])
def test_markers_land_where_projectpoints_says_in_both_hand_cameras(cameras, tilt):
    placed = PlacedItem(marker_item(25.0), x_mm=BELT_CENTRE_X_MM - 20, y_mm=PICK_STATION_Y_MM + 15, theta_deg=-120)
    _, (left, right) = nominal_view(cameras, placed, tilt_deg=tilt)
    for cam in (left, right):
        img = render(cam, Scene([placed], glints=False), noise=False)
        expected = cam.project(_marker_world(placed))
        # The corners of the image are far from the centre: distortion matters there.
        assert np.abs(expected - [cam.width / 2, cam.height / 2]).max() > 40
        found = _match(expected, _dark_blob_centroids(img))
        assert np.abs(found - expected).max() < 0.3, cam.name


def test_stereo_triangulation_of_rendered_markers_gives_their_depth(cameras):
    placed = PlacedItem(marker_item(30.0), x_mm=BELT_CENTRE_X_MM + 10, y_mm=PICK_STATION_Y_MM - 10, theta_deg=15)
    _, (left, right) = nominal_view(cameras, placed)
    truth = _marker_world(placed)
    seen = []
    for cam in (left, right):
        img = render(cam, Scene([placed], glints=False), noise=False)
        found = _match(cam.project(truth), _dark_blob_centroids(img))
        seen.append(cam.undistort_pixels(found))
    projections = [cam.T_cam_world[:3] for cam in (left, right)]
    homogeneous = cv2.triangulatePoints(projections[0], projections[1], seen[0].T, seen[1].T)
    points = (homogeneous[:3] / homogeneous[3]).T
    # Depth (world z) of the top surface within 1 mm, and every point within 1.5 mm.
    assert np.abs(points[:, 2] - truth[:, 2]).max() < 1.0
    assert np.linalg.norm(points - truth, axis=1).max() < 1.5
    # The disparity shrinks for a nearer surface (toed-in pair converging at 685 mm).
    assert np.allclose(points[:, 2], placed.top_z_mm, atol=1.0)


def test_thick_item_shows_darker_side_walls_and_a_shadow_in_an_oblique_camera(cameras):
    item = Item.from_arrays(np.full((240, 240, 3), 0.7, np.float32), thickness_mm=40.0, side_bgr=(0.35, 0.35, 0.35))
    placed = PlacedItem(item, x_mm=BELT_CENTRE_X_MM, y_mm=PICK_STATION_Y_MM)
    _, (left, _right) = nominal_view(cameras, placed)
    img = render(left, Scene([placed], glints=False), noise=False).astype(float)
    hx, hy = item.half_extent_mm
    square = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])

    def polygon(z: float) -> np.ndarray:
        local = np.column_stack([square, np.full(4, z), np.ones(4)])
        pixels = left.project((local @ placed.T_world_item.T)[:, :3])
        canvas = np.zeros(img.shape[:2], np.uint8)
        cv2.fillPoly(canvas, [np.round(pixels * 16).astype(np.int32)], 1, shift=4)
        return canvas.astype(bool)

    top, bottom = polygon(item.thickness_mm), polygon(0.0)
    eroded_top = cv2.erode(top.astype(np.uint8), np.ones((5, 5))).astype(bool)
    walls = cv2.erode((bottom & ~cv2.dilate(top.astype(np.uint8), np.ones((5, 5))).astype(bool)).astype(np.uint8),
                      np.ones((3, 3))).astype(bool)
    assert walls.sum() > 300          # the left camera looks at one side of the slab
    grey = img.mean(axis=2)
    assert grey[walls].mean() < 0.75 * grey[eroded_top].mean()
    # The shadow: belt just outside the silhouette is darker than belt far away.
    silhouette = (top | bottom).astype(np.uint8)
    ring = cv2.dilate(silhouette, np.ones((7, 7))).astype(bool) & ~cv2.dilate(silhouette, np.ones((3, 3))).astype(bool)
    far = ~cv2.dilate(silhouette, np.ones((61, 61))).astype(bool)
    green = img[..., 1]
    belt = np.abs(np.arange(img.shape[1]) - img.shape[1] / 2)[None, :] < 150
    assert green[ring].mean() < 0.9 * green[far & belt].mean()


def test_mean_brightness_rises_with_lux_and_relative_noise_falls(model_cam):
    item = Item.from_texture("plain_pink", (200, 200), 10, seed=2)
    placed = PlacedItem(item, x_mm=BELT_CENTRE_X_MM, y_mm=MODEL_STATION_Y_MM)
    means, relative_noise = [], []
    for lux in (100, 400, 700, 1000, 1300):
        first = render(model_cam, Scene([placed], Lighting(lux), seed=1)).astype(float)
        second = render(model_cam, Scene([placed], Lighting(lux), seed=2)).astype(float)
        means.append(first.mean())
        patch = slice(400, 560), slice(560, 720)      # on the pink top surface
        relative_noise.append((first[patch] - second[patch]).std() / first[patch].mean())
    assert all(a < b for a, b in zip(means, means[1:]))
    assert relative_noise[0] > 2 * relative_noise[-1]
    # At 100 lx the image is dark; at 1300 lx a white bag clips.
    assert means[0] < 20
    white = PlacedItem(Item.from_texture("astronaut", (200, 200), 10, seed=2), x_mm=BELT_CENTRE_X_MM,
                       y_mm=MODEL_STATION_Y_MM)
    bright = render(model_cam, Scene([white], Lighting(1300), seed=1))
    assert (bright == 255).sum() > 500


def test_led_and_fluorescent_differ_in_colour_balance(model_cam):
    empty = [render(model_cam, Scene(lighting=Lighting(700, source), seed=1), noise=False).reshape(-1, 3).mean(axis=0)
             for source in ("fluorescent", "led")]
    blue_over_red = [bgr[0] / bgr[2] for bgr in empty]
    assert blue_over_red[1] > 1.15 * blue_over_red[0]


def _glint_cells(cam, placed: PlacedItem, cell_mm: float = 4.0) -> set[tuple[int, int]]:
    """Cells of the item's top face (in item mm) where this camera sees glints."""
    scene_on = Scene([placed], Lighting(700), glints=True)
    scene_off = Scene([placed], Lighting(700), glints=False)
    difference = render(cam, scene_on, noise=False).astype(int) - render(cam, scene_off, noise=False).astype(int)
    v, u = np.nonzero(difference.min(axis=2) > 40)
    rays = np.column_stack([cam.undistort_pixels(np.column_stack([u, v])), np.ones(len(u))])
    T = np.linalg.inv(placed.T_world_item) @ cam.T_world_cam
    origin, directions = T[:3, 3], rays @ T[:3, :3].T
    scale = (placed.item.thickness_mm - origin[2]) / directions[:, 2]
    on_top = origin + directions * scale[:, None]
    return {tuple(c) for c in np.floor(on_top[:, :2] / cell_mm).astype(int)}


def test_glints_sit_in_different_places_for_the_two_cameras(cameras):
    placed = PlacedItem(Item.from_texture("plain_navy", (220, 220), 10, seed=5),
                        x_mm=BELT_CENTRE_X_MM, y_mm=PICK_STATION_Y_MM, theta_deg=10)
    _, (left, right) = nominal_view(cameras, placed)
    left_cells, right_cells = _glint_cells(left, placed), _glint_cells(right, placed)
    assert len(left_cells) > 10 and len(right_cells) > 10
    overlap = len(left_cells & right_cells) / len(left_cells | right_cells)
    assert overlap < 0.5


def test_rendering_is_deterministic_per_seed_and_camera(cameras):
    placed = PlacedItem(Item.from_texture("dots", (150, 150), 15, seed=3), x_mm=BELT_CENTRE_X_MM, y_mm=0)
    _, (left, right) = nominal_view(cameras, placed)
    scene = Scene([placed], Lighting(400, "led"), seed=11)
    first = render(left, scene)
    assert np.array_equal(first, render(left, scene))
    assert not np.array_equal(first, render(left, Scene([placed], Lighting(400, "led"), seed=12)))
    noise_left = first.astype(int) - render(left, scene, noise=False)
    noise_right = render(right, scene).astype(int) - render(right, scene, noise=False)
    assert not np.array_equal(noise_left, noise_right)


def test_empty_scene_renders_the_green_belt_only(model_cam):
    img = render(model_cam, Scene(lighting=Lighting(700), seed=4))
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)
    on_belt = hsv[:, 400:880]           # the 500 mm belt spans ~560 px around the centre
    hue = on_belt[..., 0].astype(float)
    assert 45 <= np.median(hue) <= 75   # green on OpenCV's 0–180 hue scale
    assert np.percentile(np.abs(hue - np.median(hue)), 99) < 15
    assert (img[..., 1].astype(int) > img[..., 2].astype(int) + 10)[:, 400:880].mean() > 0.99
    # The same as a scene whose only item lies far outside the view.
    far = PlacedItem(Item.from_texture("plain_red", (150, 150), 10), x_mm=BELT_CENTRE_X_MM, y_mm=3000)
    assert np.array_equal(img, render(model_cam, Scene([far], Lighting(700), seed=4)))


def test_two_items_both_appear(model_cam):
    red = PlacedItem(Item.from_texture("plain_red", (150, 150), 10), x_mm=BELT_CENTRE_X_MM - 120, y_mm=MODEL_STATION_Y_MM)
    blue = PlacedItem(Item.from_texture("plain_navy", (150, 150), 10), x_mm=BELT_CENTRE_X_MM + 120, y_mm=MODEL_STATION_Y_MM)
    img = render(model_cam, Scene([red, blue], glints=False), noise=False).astype(int)
    for placed, channel in ((red, 2), (blue, 0)):
        u, v = model_cam.project(placed.T_world_item[:3, 3][None] + [0, 0, 10])[0].round().astype(int)
        pixel = img[v, u]
        assert pixel[channel] == pixel.max() and pixel[channel] > pixel[1] + 20


def test_belt_texture_moves_with_the_belt_position(model_cam):
    still = render(model_cam, Scene(belt_position_mm=0.0), noise=False)
    moved = render(model_cam, Scene(belt_position_mm=50.0), noise=False)
    assert not np.array_equal(still, moved)
    # 50 mm along world +y is 50 mm / (900 mm / 1010 px) ≈ 56 px toward −v.
    shift = int(round(50.0 * model_cam.K[1, 1] / 900.0))
    a = still[300:660, 500:780].astype(float)
    b = moved[300 - shift:660 - shift, 500:780].astype(float)
    c = moved[300:660, 500:780].astype(float)
    assert np.abs(a - b).mean() < 0.5 * np.abs(a - c).mean()


def test_a_tilted_item_given_as_a_full_pose_renders_where_projectpoints_says(cameras):
    angle = np.radians(6.0)
    tilt = np.array([[1, 0, 0], [0, np.cos(angle), -np.sin(angle)], [0, np.sin(angle), np.cos(angle)]])
    T = np.eye(4)
    T[:3, :3] = tilt @ np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])     # turned 90°, then tilted 6° about x
    T[:3, 3] = (BELT_CENTRE_X_MM + 15, PICK_STATION_Y_MM - 5, -175.0)
    placed = PlacedItem(marker_item(10.0), T_world_item=T)
    _, (left, right) = nominal_view(cameras, PlacedItem(placed.item, x_mm=T[0, 3], y_mm=T[1, 3]))
    for cam in (left, right):
        img = render(cam, Scene([placed], glints=False), noise=False)
        expected = cam.project(_marker_world(placed))
        found = _match(expected, _dark_blob_centroids(img))
        assert np.abs(found - expected).max() < 0.3, cam.name


def test_render_does_not_keep_state_between_scenes(cameras, model_cam):
    """The caches hold geometry only: a scene renders the same before and after others."""
    placed = PlacedItem(Item.from_texture("rocket", (130, 130), 14, seed=7), x_mm=BELT_CENTRE_X_MM, y_mm=MODEL_STATION_Y_MM)
    scene = Scene([placed], Lighting(1000, "led"), seed=5, belt_position_mm=12.5)
    first = render(model_cam, scene)
    render(model_cam, Scene(lighting=Lighting(300), seed=9, belt_position_mm=77.0))
    assert np.array_equal(first, render(model_cam, scene))


def test_a_deformed_cloth_moves_its_print_at_most_the_amplitude_and_not_as_a_whole():
    rng = np.random.default_rng(3)
    item = Item.from_arrays(rng.random((120, 160, 3)).astype(np.float32))
    warped = item.deformed(3.0, seed=4)
    assert warped.texture.shape == item.texture.shape and warped.size_mm == item.size_mm
    # Phase correlation of patches: the print at the centre stays, elsewhere it moved ≤ 3 mm (6 px at 2 px/mm).
    def shift(row, col):
        a = np.ascontiguousarray(item.texture[row - 16:row + 16, col - 16:col + 16, 1], np.float64)
        b = np.ascontiguousarray(warped.texture[row - 16:row + 16, col - 16:col + 16, 1], np.float64)
        return np.hypot(*cv2.phaseCorrelate(a, b)[0])

    shifts = [shift(r, c) for r in (20, 60, 100) for c in (20, 80, 140)]
    assert max(shifts) <= 6.5 and max(shifts) > 0.5
    # No rigid part: the print's centre of mass (of a pattern with a mark) does not move.
    marked = Item.from_arrays(np.pad(np.ones((8, 8, 3), np.float32), ((56, 56), (76, 76), (0, 0))))
    warped_mark = marked.deformed(3.0, seed=4).texture[..., 1]
    rows, cols = np.nonzero(warped_mark > 0.5)
    assert abs(rows.mean() - 59.5) < 6.5 and abs(cols.mean() - 79.5) < 6.5


def test_motion_blur_keeps_the_mean_and_jpeg_keeps_the_size():
    from sim_backends.scene.camera_effects import jpeg, motion_blur

    image = np.random.default_rng(1).integers(0, 256, (48, 64, 3)).astype(np.uint8)
    blurred = motion_blur(image, 2.5, 30.0)
    assert abs(float(blurred.mean()) - float(image.mean())) < 1.0 and blurred.std() < image.std()
    assert jpeg(image, 80).shape == image.shape


def test_sensor_noise_is_in_every_channel(model_cam):
    scene = Scene(lighting=Lighting(700, "fluorescent"), seed=2)
    cam = model_cam
    difference = render(cam, scene).astype(float) - render(cam, scene, noise=False).astype(float)
    spread = difference.reshape(-1, 3).std(axis=0)
    assert np.all(spread > 1.0), spread  # shot noise of a ~100 DN belt is ~4 DN in B, G and R alike
