"""θ modulo a half turn (the pad square is symmetric), the retry seed."""

from __future__ import annotations

import pytest

from cellctl.cell.vision import half_turn


@pytest.mark.parametrize("theta, expected", [(0.0, 0.0), (89.0, 89.0), (90.0, -90.0), (179.5, -0.5),
                                             (-179.5, 0.5), (-91.0, 89.0), (270.0, -90.0)])
def test_half_turn_keeps_theta_in_minus_90_to_90(theta, expected):
    assert half_turn(theta) == pytest.approx(expected)
    assert -90.0 <= half_turn(theta) < 90.0


def test_the_second_search_runs_with_the_same_seeds_in_the_worker(tmp_path):
    """An empty belt: not found, so both searches run (seed, seed + 7919), in either place."""
    from dataclasses import replace

    from cellctl.cell.vision import RetryingVision
    from cellctl.config.cameras import load_cameras
    from sim_backends.demo import CAMERAS_PATH, demo_items, make_case

    cameras = load_cameras(CAMERAS_PATH)
    item = demo_items(1)[0]
    scene, empty = make_case(cameras, item, seed=3), make_case(cameras, item, seed=3, pick_item=None)
    here = RetryingVision(cameras, scene.background, tmp_path, seed=2)
    here.build_model("item", scene.photo)
    expected = here.recognize("item", empty.left, empty.right)
    with RetryingVision(cameras, scene.background, tmp_path, seed=2, worker=True) as there:
        pose = there.recognize("item", empty.left, empty.right)
    assert not pose.found and here.extra_searches == there.extra_searches == 1
    assert replace(pose, elapsed_ms=0.0) == replace(expected, elapsed_ms=0.0)
