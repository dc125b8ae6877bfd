import numpy as np
import pytest

from cellctl.vision.camera import PinholeCamera
from cellctl.vision.fitness import FitnessConstants, StereoScorer
from cellctl.vision.photomodel import build_photo_model
from cellctl.vision.poses import pose4_to_matrix
from tests.cellctl.vision.synthetic import BELT_BGR, Item, Placement, render, texture, true_pose

D = 900.0


@pytest.fixture(scope="module")
def scene(cameras, model_camera):
    item = Item(texture("patches", seed=3), (150, 120), 10.0)
    at_photo = Placement(item, 20.0, 10.0, 0.0)
    model = build_photo_model(render(model_camera, np.eye(4), [], D, seed=1),
                              render(model_camera, np.eye(4), [at_photo], D, seed=2), model_camera, D)
    left, right = PinholeCamera.from_config(cameras.left), PinholeCamera.from_config(cameras.right)
    at_pick = Placement(item, 5.0, -8.0, 35.0)
    belt_z = 685.0 + item.thickness_mm
    images = [render(c, np.linalg.inv(c.T_hand_cam), [at_pick], belt_z, seed=s) for c, s in ((left, 3), (right, 4))]
    truth = true_pose(model.origin_px, model_camera, at_photo, D, at_pick, belt_z)
    return model, left, right, images, truth


def test_fitness_peaks_at_the_true_pose(scene):
    model, left, right, images, truth = scene
    scorer = StereoScorer(model, left, right)
    features = scorer.features(*images)
    offsets = np.array([[0, 0, 0, 0], [8, 0, 0, 0], [0, -8, 0, 0], [0, 0, 40, 0], [0, 0, 0, 10], [30, 30, 0, 90]])
    fitness = scorer.hue_fitness(pose4_to_matrix(truth + offsets), features)
    assert np.argmax(fitness) == 0
    assert fitness[0] > 0.8 * scorer.max_fitness
    photometric = scorer.photometric_score(pose4_to_matrix(truth + offsets), features)
    assert np.argmax(photometric) == 0 and photometric[0] > 0.9


def _uniform(colour, shape=(480, 640)):
    return np.full(shape + (3,), colour, np.uint8)


def test_votes_of_eqs_6_and_7_one_case_at_a_time(scene):
    model, left, right, _, truth = scene
    constants = FitnessConstants()
    scorer = StereoScorer(model, left, right, constants)
    T = pose4_to_matrix(truth[None])
    n_in, n_out = len(model.inner), len(model.outer)
    (uv_l, vis_l), (uv_r, vis_r) = scorer.project(T)
    assert vis_l.all() and vis_r.all()  # all dots in view, so every dot votes

    # All belt: S_in dots lie on the background (-0.005 each, Eq. 6 case B), S_out dots +0.1 (Eq. 7 case C).
    belt = scorer.features(_uniform(BELT_BGR), _uniform(BELT_BGR))[0]
    f_belt = scorer.hue_fitness(T, (belt, belt))[0]
    import cv2

    belt_hue = cv2.cvtColor(np.uint8([[BELT_BGR]]), cv2.COLOR_BGR2HSV)[0, 0, 0] * 2.0
    d = np.abs(model.inner.hue_deg - belt_hue) % 360
    matches_belt = model.inner.chromatic & (np.minimum(d, 360 - d) <= 30)
    expected = (constants.inner_match * matches_belt.sum()
                + constants.inner_on_background * (n_in - matches_belt.sum())
                + constants.outer_on_background * n_out)
    assert f_belt == pytest.approx(expected)

    # All one non-belt hue (pure blue): matching S_in dots +2 (case A), S_out dots -0.5 (case D), others 0.
    blue = scorer.features(_uniform((255, 0, 0)), _uniform((255, 0, 0)))[0]
    blue_hue = 240.0
    d = np.abs(model.inner.hue_deg - blue_hue) % 360
    matches_blue = model.inner.chromatic & (np.minimum(d, 360 - d) <= 30)
    expected = constants.inner_match * matches_blue.sum() + constants.outer_otherwise * n_out
    assert scorer.hue_fitness(T, (blue, blue))[0] == pytest.approx(expected)


def test_eq5_averages_the_two_cameras(scene):
    model, left, right, images, truth = scene
    scorer = StereoScorer(model, left, right)
    T = pose4_to_matrix(truth[None])
    real = scorer.features(*images)
    belt = scorer.features(_uniform(BELT_BGR), _uniform(BELT_BGR))[0]
    both = scorer.hue_fitness(T, real)[0]
    # F = (F_L + F_R) / 2 where F_L uses the left camera's projection: check against per-camera halves.
    mixed = scorer.hue_fitness(T, (real[0], belt))[0] + scorer.hue_fitness(T, (belt, real[1]))[0]
    belt_only = scorer.hue_fitness(T, (belt, belt))[0]
    assert both == pytest.approx(mixed - belt_only)
    assert both != pytest.approx(belt_only)


def test_dots_outside_the_images_vote_nothing(scene):
    model, left, right, images, truth = scene
    scorer = StereoScorer(model, left, right)
    features = scorer.features(*images)
    far_away = pose4_to_matrix([[5000.0, 0.0, 685.0, 0.0]])
    assert scorer.hue_fitness(far_away, features)[0] == 0.0
    assert scorer.photometric_score(far_away, features)[0] == pytest.approx(0.0, abs=1e-6)
