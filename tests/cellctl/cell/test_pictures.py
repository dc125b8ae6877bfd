"""The items' camera pictures for the panel: drawn by the CLI's own drawings from the ledger's
files and the kept hand pair, once per recognition, bounded, refused with the reason."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import pytest

from cellctl.cell.pictures import KEEP_PAIRS, Pictures, encode_bounded
from cellctl.config.cameras import load_cameras
from cellctl.errors import SupervisorError
from cellctl.ledger import Ledger
from cellctl.supervisor.vision_adapter import PhotoModelVision
from cellctl.vision.camera import PinholeCamera
from cellctl.vision.draw import overlay
from cellctl.vision.fitness import StereoScorer
from cellctl.vision.photomodel import PhotoModel
from sim_backends.demo import CAMERAS_PATH, demo_items, make_case


@pytest.fixture(scope="module")
def recognised(tmp_path_factory):
    """One rendered item: modelled, recognised, recorded in a ledger."""
    folder = tmp_path_factory.mktemp("pictures")
    cameras = load_cameras(CAMERAS_PATH)
    scene = make_case(cameras, demo_items(1)[0], seed=3)
    vision = PhotoModelVision(cameras, scene.background, folder / "models")
    files = vision.build_model("item-1", scene.photo)
    pose = vision.recognize("item-1", scene.left, scene.right)
    ledger = Ledger.open(folder / "ledger.sqlite3")
    ledger.add_item("item-1")
    ledger.record_model("item-1", photo_path=files.photo_path, model_path=files.model_path)
    yield cameras, scene, files, pose, ledger
    ledger.close()


def decoded(picture: dict) -> np.ndarray:
    image = cv2.imdecode(np.frombuffer(base64.b64decode(picture["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert image is not None and (image.shape[1], image.shape[0]) == (picture["width"], picture["height"])
    return image


def test_the_overlay_is_the_clis_picture_of_the_kept_pair(recognised):
    cameras, scene, files, pose, ledger = recognised
    pictures = Pictures(cameras, ledger)
    with pytest.raises(SupervisorError, match="no hand pair of item item-1"):
        pictures.picture("item-1", "overlay")
    pictures.on_cycle_event("recognition", {"item": "item-1", "pose": pose, "left": scene.left, "right": scene.right})
    picture = pictures.picture("item-1", "overlay")
    assert picture["found"] is pose.found is True and picture["pose"]["theta_deg"] == pose.theta_deg
    # What `cellctl recognize --overlay` draws for that pair and pose (JPEG: nearly the same pixels).
    scorer = StereoScorer(PhotoModel.load(files.model_path), PinholeCamera.from_config(cameras.left),
                          PinholeCamera.from_config(cameras.right))
    expected = overlay(scorer, scene.left, scene.right, (pose.x_mm, pose.y_mm, pose.z_mm, pose.theta_deg),
                       pose.scale, pose.found)
    image = decoded(picture)
    assert image.shape == expected.shape == (scene.left.shape[0], 2 * scene.left.shape[1], 3)
    assert base64.b64decode(picture["data"]) == encode_bounded(expected)  # the same picture, the same JPEG
    drawn = np.any(expected != np.hstack([scene.left, scene.right]), axis=2)
    assert drawn[40:].sum() > 1000  # the dots and the outline (below the header bar) are drawn on the pair
    assert pictures.picture("item-1", "overlay") is picture  # drawn once per recognition


def test_the_entry_picture_shows_the_models_dots_on_the_ledgers_photo(recognised):
    cameras, scene, files, _, ledger = recognised
    image = decoded(Pictures(cameras, ledger).picture("item-1", "entry"))
    photo = cv2.imread(str(files.photo_path))
    assert image.shape == photo.shape
    model = PhotoModel.load(files.model_path)
    u, v = np.round(model.inner.uv[len(model.inner) // 2]).astype(int)
    assert image[v, u, 0] < 100 and image[v, u, 1] > 150 and image[v, u, 2] > 150  # a yellow S_in dot (BGR)


def test_pictures_are_refused_with_the_reason(recognised):
    cameras, scene, _, pose, ledger = recognised
    pictures = Pictures(cameras, ledger)
    with pytest.raises(SupervisorError, match="unknown item 'item-404'"):
        pictures.picture("item-404", "entry")
    ledger.add_item("item-2")
    with pytest.raises(SupervisorError, match="item item-2 has no model photo yet"):
        pictures.picture("item-2", "entry")
    for number in range(KEEP_PAIRS + 1):  # the oldest pair goes: bounded memory
        pictures.on_cycle_event("recognition", {"item": f"other-{number}", "pose": pose, "left": scene.left,
                                                "right": scene.right})
    pictures.on_cycle_event("recognition", {"item": "item-1", "seconds": 1.0})  # no pair: ignored
    assert "other-0" not in pictures._pairs and len(pictures._pairs) == KEEP_PAIRS
