"""The simulated cell's true cameras: the nominal ``cameras.yaml`` plus a calibration error.

A real cell's cameras never match the file they were ordered with; this is
what a calibration has to find.  The error is that of a good real calibration
(the figures of the calibration bench, ``docs/calibration.md``), drawn per
hand camera from a seeded generator:

- focal length fx × (1 ± 0.3 %), fy = fx × (1 ± 0.1 %), the principal point ± 2 px,
  each distortion coefficient × (1 ± 10 %);
- the pair's pose on the hand T_hand_L off by ± 0.15° / ± 0.6 mm (per axis), and the
  right camera's pose relative to the left T_L_R by ± 0.2° / ± 1.5 mm.

The entry (model) camera is left as it is (``cellctl calibrate model`` has its own bench).

``sim.camera_error`` of the cell configuration (and ``cellctl sim up --camera-error``):
``none`` (the true cameras are the file: the default), ``realistic`` (the draw of
seed :data:`REALISTIC_SEED`) or a seed (another draw).

>>> from cellctl.config.cameras import load_cameras
>>> nominal = load_cameras("config/cameras.yaml")
>>> true = cameras_with_error(nominal, "realistic")
>>> bool(abs(true.left.K[0][0] / nominal.left.K[0][0] - 1) <= 0.003), true.model == nominal.model
(True, True)
>>> cameras_with_error(nominal, "none") is nominal
True
>>> error_seed("7"), error_seed("none"), error_seed("realistic") == REALISTIC_SEED
(7, None, True)
>>> error_seed("often")
Traceback (most recent call last):
...
ValueError: camera error must be none, realistic or a seed (an integer >= 0), got 'often'
"""

from __future__ import annotations

import cv2
import numpy as np

from cellctl.config.cameras import CamerasConfig

REALISTIC_SEED = 1
CAMERA_ERROR_CHOICES = "none, realistic or a seed (an integer >= 0)"


def error_seed(spec: str | int) -> int | None:
    """The seed of a camera-error setting (None: no error); ValueError for anything else."""
    if isinstance(spec, bool):
        raise ValueError(f"camera error must be {CAMERA_ERROR_CHOICES}, got {spec!r}")
    if isinstance(spec, int):
        if spec < 0:
            raise ValueError(f"camera error must be {CAMERA_ERROR_CHOICES}, got {spec!r}")
        return spec
    text = str(spec).strip().lower()
    if text == "none":
        return None
    if text == "realistic":
        return REALISTIC_SEED
    if text.isdigit():
        return int(text)
    raise ValueError(f"camera error must be {CAMERA_ERROR_CHOICES}, got {spec!r}")


def small_motion(rng: np.random.Generator, deg: float, mm: float) -> np.ndarray:
    """A 4×4 rigid motion: a rotation vector and a translation, each component uniform in ±deg / ±mm."""
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(np.radians(rng.uniform(-deg, deg, 3)).reshape(3, 1))[0]
    T[:3, 3] = rng.uniform(-mm, mm, 3)
    return T


def true_cameras_data(nominal: CamerasConfig, rng: np.random.Generator) -> dict:
    """A cameras.yaml mapping of true hand cameras: ``nominal`` plus one draw of the error."""
    data = nominal.model_dump()
    T_hand_L = small_motion(rng, 0.15, 0.6) @ nominal.left.T_hand_cam_array
    T_L_R = np.linalg.inv(nominal.left.T_hand_cam_array) @ nominal.right.T_hand_cam_array @ small_motion(rng, 0.2, 1.5)
    for side, cam, T in (("left", nominal.left, T_hand_L), ("right", nominal.right, T_hand_L @ T_L_R)):
        K = cam.K_array.copy()
        K[0, 0] *= 1 + rng.uniform(-0.003, 0.003)
        K[1, 1] = K[0, 0] * (1 + rng.uniform(-0.001, 0.001))
        K[:2, 2] += rng.uniform(-2.0, 2.0, 2)
        dist = cam.dist_array * rng.uniform(0.9, 1.1, 5)
        data[side].update(K=K.tolist(), dist=dist.tolist(), T_hand_cam=T.tolist())
    return data


def cameras_with_error(nominal: CamerasConfig, spec: str | int) -> CamerasConfig:
    """The true cameras for a ``sim.camera_error`` setting (``nominal`` itself for none)."""
    seed = error_seed(spec)
    if seed is None:
        return nominal
    return CamerasConfig.model_validate(true_cameras_data(nominal, np.random.default_rng(seed)))
