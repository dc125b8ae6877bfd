"""The compiled per-dot loops against plain numpy versions of the same sums."""

import cv2
import numpy as np

from cellctl.vision import kernels
from cellctl.vision.camera import PinholeCamera

K = np.array([[400.0, 0, 159.5], [0, 400.0, 119.5], [0, 0, 1]])
CAMERA = PinholeCamera(K, np.zeros(5), (320, 240))


def _scene(seed=0, count=7):
    rng = np.random.default_rng(seed)
    points = np.column_stack([rng.uniform(-60, 60, (300, 2)), np.zeros(300)]).astype(np.float32)
    T = np.tile(np.eye(4), (count, 1, 1))
    T[:, :3, 3] = np.column_stack([rng.uniform(-40, 40, (count, 2)), rng.uniform(500, 700, count)])
    T[-1, :3, 3] = (400.0, 0.0, 600.0)  # mostly off the image
    return rng, points, T


def _pixels(points, T):
    uv, visible = CAMERA.project(points, T)
    return uv[..., 0], uv[..., 1], visible


def test_hue_votes_are_the_table_lookups_of_the_nearest_pixels():
    rng, points, T = _scene()
    code = rng.integers(0, 182, 320 * 240).astype(np.uint8)
    n_inner = 200
    inner_offset = (rng.integers(0, 181, n_inner) * 182).astype(np.int32)
    inner_table = rng.choice(np.float32([2.0, -0.005, 0.0]), 181 * 182)
    outer_table = rng.choice(np.float32([0.1, -0.5]), 182)
    votes, matched = kernels.hue_votes(T, points, np.array([400.0, 400.0, 159.5, 119.5]), 320, 240, code,
                                       inner_offset, inner_table, outer_table, n_inner, np.float32(2.0))
    u, v, visible = _pixels(points, T)
    index = np.clip(v + 0.5, 0, 239).astype(int) * 320 + np.clip(u + 0.5, 0, 319).astype(int)
    c = code[index]
    expected = np.concatenate([inner_table[inner_offset + c[:, :n_inner]], outer_table[c[:, n_inner:]]], axis=1)
    expected = np.where(visible, expected, 0.0)  # a dot out of view votes 0
    assert not visible[-1].all() and visible[0].all()
    np.testing.assert_allclose(votes, expected.sum(axis=1), rtol=1e-6)
    np.testing.assert_array_equal(matched, (expected[:, :n_inner] == 2.0).sum(axis=1))


def test_colour_ncc_is_the_weighted_ncc_of_bilinear_samples():
    rng, points, T = _scene(1)
    blurred = cv2.GaussianBlur(rng.integers(0, 256, (240, 320, 4)).astype(np.uint8), (7, 7), 2.0)
    blurred[..., 3] = 255
    colours = rng.normal(0, 30, (len(points), 3)).astype(np.float32)
    score = kernels.colour_ncc(T, points, np.array([400.0, 400.0, 159.5, 119.5]), blurred, colours, 8.0, np.zeros(3))
    u, v, visible = _pixels(points, T)
    sampled = cv2.remap(blurred.astype(np.float32), u.astype(np.float32), v.astype(np.float32), cv2.INTER_LINEAR,
                        borderMode=cv2.BORDER_REPLICATE)
    for m in range(len(T)):
        seen = visible[m]
        if seen.sum() < 8:
            assert score[m] == 0.0
            continue
        nccs = [np.corrcoef(colours[seen, c], sampled[m][seen, c])[0, 1] for c in range(3)]
        assert abs(score[m] - np.mean(nccs) * seen.mean()) < 2e-3
