"""Corners found on rendered boards land on the true projections."""

from __future__ import annotations

import numpy as np

from cellctl.calibration.detection import MIN_CORNERS, BoardDetector
from sim_backends.scene.board import random_board_poses, render_board, transform_points

from .conftest import board_config, make_truth, render_cameras


def test_corners_are_sub_pixel_and_a_blank_image_has_none():
    board = board_config()
    left, _ = render_cameras(make_truth())
    detector = BoardDetector(board)
    errors = []
    for i, T in enumerate(random_board_poses([left], board.cv_board, 3, distance_mm=(450, 800), seed=11)):
        detection, reason = detector.detect(render_board(left, board.cv_board, T, seed=i))
        assert detection is not None, reason
        assert len(detection) >= MIN_CORNERS
        truth = left.project(transform_points(T, detection.object_points))
        errors.append(detection.image_points - truth)
    errors = np.concatenate(errors)
    assert np.sqrt(np.mean((errors ** 2).sum(axis=1))) < 0.15
    assert np.abs(errors).max() < 0.5
    blank = np.full((480, 640, 3), 128, np.uint8)
    detection, reason = detector.detect(blank)
    assert detection is None and reason == "board not found"
