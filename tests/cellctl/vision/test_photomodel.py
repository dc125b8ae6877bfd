import numpy as np
import pytest

from cellctl.errors import InputError
from cellctl.vision.hue import circular_difference_deg, circular_mean_deg
from cellctl.vision.photomodel import FORMAT_VERSION, ModelBuildSettings, PhotoModel, build_photo_model
from tests.cellctl.vision.synthetic import Item, Placement, render, texture

D = 900.0


_CACHE: dict = {}


def _photos(model_camera, tex="patches", size=(150, 120), thickness=10.0, at=(40.0, -30.0, 20.0), gain=1.0):
    key = (tex, size, thickness, at, gain)
    if key not in _CACHE:
        _CACHE[key] = _render_photos(model_camera, tex, size, thickness, at, gain)
    return _CACHE[key]


def _render_photos(model_camera, tex, size, thickness, at, gain):
    item = Item(texture(tex, seed=1), size, thickness)
    background = render(model_camera, np.eye(4), [], D, gain=gain, seed=1)
    photo = render(model_camera, np.eye(4), [Placement(item, *at)], D, gain=gain, seed=2)
    return background, photo, item


def test_region_origin_and_dot_counts(model_camera):
    background, photo, item = _photos(model_camera)
    settings = ModelBuildSettings(n_inner=1500, n_outer=600)
    model = build_photo_model(background, photo, model_camera, D, settings)
    # The item's centre (40, -30) mm at the top-surface depth projects here:
    top = D - item.thickness_mm
    centre_uv, _ = model_camera.project(np.array([[40.0, -30.0, top]]), np.eye(4)[None])
    assert np.hypot(*(np.array(model.origin_px) - centre_uv[0, 0])) < 3.0
    assert 0.8 * 1500 < len(model.inner) < 1.2 * 1500
    assert 0.7 * 600 < len(model.outer) < 1.3 * 600
    # Region area in mm² at the nominal depth: the item's area scaled by ((D − 20) / (D − 10))².
    expected = 150 * 120 * ((D - 20) / top) ** 2
    assert model.area_mm2 == pytest.approx(expected, rel=0.05)
    assert np.all(model.inner.position_mm[:, 2] == 0)
    assert np.allclose(model.inner.position_mm[:, :2].mean(axis=0), 0, atol=0.5)
    # Outer dots lie outside the region: farther from the origin than the inner ones on average.
    assert np.linalg.norm(model.outer.position_mm, axis=1).mean() > np.linalg.norm(model.inner.position_mm, axis=1).mean()


def test_background_hue_is_the_belts(model_camera):
    background, photo, _ = _photos(model_camera)
    model = build_photo_model(background, photo, model_camera, D)
    import cv2

    belt_hue = cv2.cvtColor(np.uint8([[[40, 150, 60]]]), cv2.COLOR_BGR2HSV)[0, 0, 0] * 2.0
    assert circular_difference_deg(model.background_hue_deg, belt_hue) < 4.0


def test_grey_cloth_is_segmented_by_saturation(model_camera):
    background, photo, _ = _photos(model_camera, tex="grey", size=(130, 130))
    model = build_photo_model(background, photo, model_camera, D)
    assert model.area_mm2 == pytest.approx(130 * 130 * (880 / 890) ** 2, rel=0.06)
    assert np.mean(model.inner.chromatic) < 0.2


def test_npz_round_trip(model_camera, tmp_path):
    background, photo, _ = _photos(model_camera)
    model = build_photo_model(background, photo, model_camera, D)
    model.save(tmp_path / "m.npz")
    again = PhotoModel.load(tmp_path / "m.npz")
    assert again.origin_px == model.origin_px
    assert again.settings == model.settings
    for name in ("uv", "position_mm", "hue_deg", "chromatic", "bgr"):
        np.testing.assert_array_equal(getattr(again.inner, name), getattr(model.inner, name))
        np.testing.assert_array_equal(getattr(again.outer, name), getattr(model.outer, name))


def test_other_format_version_and_garbage_are_input_errors(model_camera, tmp_path, monkeypatch):
    background, photo, _ = _photos(model_camera)
    model = build_photo_model(background, photo, model_camera, D)
    import cellctl.vision.model_file as pm

    monkeypatch.setattr(pm, "FORMAT_VERSION", FORMAT_VERSION + 1)
    model.save(tmp_path / "future.npz")
    monkeypatch.undo()
    with pytest.raises(InputError, match=f"version {FORMAT_VERSION + 1}.*reads version {FORMAT_VERSION}"):
        PhotoModel.load(tmp_path / "future.npz")
    (tmp_path / "junk.npz").write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(InputError, match="not a photo model"):
        PhotoModel.load(tmp_path / "junk.npz")
    (tmp_path / "image.png").write_bytes(b"\x89PNG\r\n")
    with pytest.raises(InputError, match="not an .npz"):
        PhotoModel.load(tmp_path / "image.png")
    with pytest.raises(InputError, match="not found"):
        PhotoModel.load(tmp_path / "absent.npz")


def test_empty_belt_photo_is_an_input_error(model_camera):
    background, _, _ = _photos(model_camera)
    with pytest.raises(InputError, match="no item found"):
        build_photo_model(background, background.copy(), model_camera, D)


def test_circular_mean_wraps_around_red():
    assert circular_difference_deg(circular_mean_deg(np.array([350.0, 20.0])), 5.0) < 1e-6
