"""The glint mask, the outline chamfer term, and the plain cloth whose turn by 180° fooled the NCC."""

import numpy as np
import pytest

from cellctl.vision.fitness import StereoScorer, resample_outline
from cellctl.vision.glints import glint_mask
from cellctl.vision.photomodel import build_photo_model
from cellctl.vision.poses import pose4_to_matrix, wrap_deg
from cellctl.vision.recognizer import Recognizer


def test_glint_mask_takes_narrow_white_streaks_not_wide_light_areas_or_colour():
    image = np.full((120, 160, 3), (30, 30, 140), np.uint8)  # a red cloth
    image[40:44, 20:60] = 250  # a glint: white, 4 px wide
    image[60:110, 90:150] = (200, 200, 200)  # a wide light grey patch of print
    image[10:14, 100:140] = (30, 30, 255)  # a narrow saturated red stroke: its darkest channel stays low
    mask = glint_mask(image, belt_value_dn=100.0, size_px=15, fraction=0.6)
    assert mask[42, 40] == 255
    assert mask[85, 120] == 0
    assert mask[12, 120] == 0
    assert not glint_mask(image, 100.0, size_px=0).any()


def test_resampled_outline_is_evenly_spaced_and_closed():
    circle = np.column_stack([50 * np.cos(np.linspace(0, 2 * np.pi, 37)[:-1]),
                              50 * np.sin(np.linspace(0, 2 * np.pi, 37)[:-1]), np.zeros(36)])
    points = resample_outline(circle, 2.0)
    gaps = np.linalg.norm(np.diff(np.vstack([points, points[:1]])[:, :2], axis=0), axis=1)
    assert abs(len(points) - 2 * np.pi * 50 / 2.0) < 3
    assert np.all(gaps < 2.05) and np.all(points[:, 2] == 0)


@pytest.fixture(scope="module")
def plain_red(cameras, model_camera):
    """Cloth No.10 of Table 1 (plain red, nearly rectangular): the hard case for θ."""
    from sim_backends.demo import make_case
    from sim_backends.scene import benchmark_items

    # seed 2 at 100 lx: the NCC-only choice of the earlier recognizer turned it by 180° for GA seeds 1 and 2.
    case = make_case(cameras, benchmark_items()[9], seed=2, lux=100)
    model = build_photo_model(case.background, case.photo, model_camera, cameras.model.belt_distance_mm)
    return case, model, np.array(case.truth(model.origin_px))


def test_outline_chamfer_is_smallest_at_the_true_pose_not_its_turns(cameras, plain_red, model_camera):
    from cellctl.vision.camera import PinholeCamera

    case, model, truth = plain_red
    scorer = StereoScorer(model, PinholeCamera.from_config(cameras.left), PinholeCamera.from_config(cameras.right))
    features = scorer.features(case.left, case.right)
    offsets = np.array([[0, 0, 0, 0], [0, 0, 0, 180], [0, 0, 0, 90], [4, 0, 0, 0], [0, -4, 0, 0], [0, 0, 0, 3]])
    distance = scorer.outline_distance(pose4_to_matrix(truth + offsets), features)
    assert np.argmin(distance) == 0
    assert distance[0] < 2.0 < distance[2]
    # The bare belt: no boundary near the outline at all, every point is capped.
    belt = np.full_like(case.left, np.array(model.background_bgr, dtype=np.uint8))
    bare = scorer.outline_distance(pose4_to_matrix(truth[None]), scorer.features(belt, belt))
    assert bare[0] == pytest.approx(scorer.constants.outline_truncation_px)


def test_photometric_score_stays_within_minus_one_and_one_off_the_image(cameras, plain_red):
    # A pose that leaves few dots in view once gave an "NCC" of 1e5 by cancellation.
    from cellctl.vision.camera import PinholeCamera

    case, model, truth = plain_red
    scorer = StereoScorer(model, PinholeCamera.from_config(cameras.left), PinholeCamera.from_config(cameras.right))
    features = scorer.features(case.left, case.right)
    poses = truth + np.array([[0, dy, dz, 0] for dy in np.linspace(-300, 300, 25) for dz in (-100, 0, 165)])
    scores = scorer.photometric_score(pose4_to_matrix(poses), features)
    assert np.all(np.abs(scores) <= 1.0) and scores.max() > 0.5


def test_plain_red_cloth_is_recognized_the_right_way_round(cameras, plain_red):
    case, model, truth = plain_red
    recognizer = Recognizer(cameras, model)
    errors = []
    for seed in range(3):
        result = recognizer.recognize(case.left, case.right, seed=seed)
        assert result.found and result.outline_distance_px < recognizer.settings.found.max_outline_px
        errors.append(abs(wrap_deg(result.theta_deg - truth[3])))
    assert max(errors) < 2.0, errors
