import numpy as np
import pytest

from cellctl.errors import InputError
from cellctl.vision.poses import wrap_deg
from cellctl.vision.recognizer import Recognizer, RecognizerSettings
from cellctl.vision.refine import RefineSettings


def _error(result, truth):
    err = np.array([result.x_mm, result.y_mm, result.z_mm, result.theta_deg]) - truth
    err[3] = wrap_deg(err[3])
    return np.abs(err)


@pytest.fixture(scope="module")
def recognizer(cameras, rendered_case):
    return Recognizer(cameras, rendered_case["model"])


def test_recognizes_a_rendered_cloth_within_a_few_mm(recognizer, rendered_case):
    case, truth = rendered_case["case"], rendered_case["truth"]
    result = recognizer.recognize(case.left, case.right, seed=1)
    assert result.found
    assert np.all(_error(result, truth) < [2.0, 2.0, 4.0, 1.0]), (result, truth)
    # The thickness the scale implies is the item's (10 mm), within the 5 % scale uncertainty's reach.
    assert abs(result.thickness_mm - case.at_pick.item.thickness_mm) < 10.0
    again = recognizer.recognize(case.left, case.right, seed=1)
    assert again.x_mm == result.x_mm and again.generations == result.generations


def test_refinement_improves_on_the_ga_alone(cameras, rendered_case):
    case, truth, model = rendered_case["case"], rendered_case["truth"], rendered_case["model"]
    ga_only = Recognizer(cameras, model, RecognizerSettings(refine=RefineSettings(enabled=False)))
    refined = Recognizer(cameras, model)
    errors_ga = np.mean([_error(ga_only.recognize(case.left, case.right, seed=s), truth) for s in range(2)], axis=0)
    errors_refined = np.mean([_error(refined.recognize(case.left, case.right, seed=s), truth) for s in range(2)], axis=0)
    assert errors_refined[2] < errors_ga[2]  # z: the flattest direction of Eq. 5
    assert np.sum(errors_refined[:2]) < np.sum(errors_ga[:2]) + 0.5


def test_not_found_on_an_empty_belt(recognizer, rendered_case):
    empty = rendered_case["empty"]
    result = recognizer.recognize(empty.left, empty.right, seed=1)
    assert not result.found
    assert result.normalized_fitness < recognizer.settings.found.min_normalized_fitness


def test_not_found_when_another_cloth_lies_there(recognizer, rendered_case):
    other = rendered_case["other"]
    result = recognizer.recognize(other.left, other.right, seed=1)
    assert not result.found


def test_wrong_image_size_is_an_input_error(recognizer):
    small = np.zeros((100, 100, 3), np.uint8)
    with pytest.raises(InputError, match="left image is 100x100 but cameras.yaml says 640x480"):
        recognizer.recognize(small, small)


def test_six_dof_search_finds_the_flat_cloth_too(cameras, rendered_case):
    case, truth, model = rendered_case["case"], rendered_case["truth"], rendered_case["model"]
    six = Recognizer(cameras, model, RecognizerSettings(pose_space="6dof"))
    result = six.recognize(case.left, case.right, seed=2)
    assert len(result.ga_pose) == 6
    assert result.found and np.all(_error(result, truth) < [3.0, 3.0, 6.0, 2.0]), (result, truth)


def test_candidate_region_lies_near_the_cloth_and_there_is_none_on_an_empty_belt(recognizer, rendered_case):
    case, truth, empty = rendered_case["case"], rendered_case["truth"], rendered_case["empty"]
    regions = recognizer.candidate_regions(recognizer.scorer.features(case.left, case.right))
    assert len(regions) == 1
    assert np.hypot(*(regions[0][:2] - truth[:2])) < 15 and abs(regions[0][2] - truth[2]) < 30
    assert recognizer.candidate_regions(recognizer.scorer.features(empty.left, empty.right)) == []


def _pair(cameras, scene, T_world_hand):
    from sim_backends.scene import RenderCamera, render
    from sim_backends.scene.rig import hand_camera_poses

    T_left, T_right = hand_camera_poses(cameras, T_world_hand)
    return (render(RenderCamera.from_config(cameras.left, T_left), scene),
            render(RenderCamera.from_config(cameras.right, T_right), scene))


def test_the_item_beside_a_larger_neighbour_is_found_and_the_neighbour_alone_never(recognizer, cameras,
                                                                                    rendered_case):
    from sim_backends.scene import Lighting, PlacedItem, Scene

    case, truth, items = rendered_case["case"], rendered_case["truth"], rendered_case["items"]
    neighbour = items[11]  # No.12, 220 × 260 mm: the larger coloured region in view
    # 15 mm gap across the belt (world x), the neighbour partly out of view.
    x, y = case.at_pick.T_world_item[0, 3], case.at_pick.T_world_item[1, 3]
    beside = PlacedItem(neighbour, x_mm=x + 85 + 15 + 130, y_mm=y, theta_deg=90.0)
    light = Lighting(700, "fluorescent")
    left, right = _pair(cameras, Scene([case.at_pick, beside], light, seed=9, belt_position_mm=900.0),
                        case.T_world_hand)
    result = recognizer.recognize(left, right, seed=3)
    assert result.found and np.all(_error(result, truth) < [2.0, 2.0, 5.0, 1.0]), (result, truth)
    # The neighbour is a candidate region too: without the item there, nothing is found.
    left, right = _pair(cameras, Scene([beside], light, seed=9, belt_position_mm=900.0), case.T_world_hand)
    assert len(recognizer.candidate_regions(recognizer.scorer.features(left, right))) >= 1
    assert not recognizer.recognize(left, right, seed=3).found


def test_a_dark_scene_is_found(recognizer, cameras, rendered_case):
    from sim_backends.demo import make_case

    model, items = rendered_case["model"], rendered_case["items"]
    dark = make_case(cameras, items[0], seed=5, lux=50.0)  # the same model photo (seed), a twentieth of its light
    result = recognizer.recognize(dark.left, dark.right, seed=1)
    assert result.found and np.all(_error(result, np.array(dark.truth(model.origin_px))) < [2.0, 2.0, 5.0, 1.0])


def test_six_dof_refinement_follows_a_hand_tilted_by_four_degrees(cameras, rendered_case):
    from sim_backends.demo import make_case

    model, items = rendered_case["model"], rendered_case["items"]
    tilted = make_case(cameras, items[0], seed=5, tilt_deg=(2.8, -2.8))  # 3.96° in all
    truth = np.array(tilted.truth(model.origin_px))
    six = Recognizer(cameras, model, RecognizerSettings(pose_space="6dof"))
    result = six.recognize(tilted.left, tilted.right, seed=2)
    assert result.found and np.all(_error(result, truth) < [2.0, 2.0, 5.0, 1.0]), (result, truth)
