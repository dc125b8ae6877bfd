"""The cycle's :class:`~cellctl.supervisor.cycle.Vision` on :mod:`cellctl.vision`.

``build_model`` saves the model camera's photo (PNG) and the photo model
(``.npz``, the format of ``cellctl model build``) under
``folder/<item id>/`` and keeps a :class:`~cellctl.vision.recognizer.Recognizer`
for the item; ``recognize`` runs it on a stereo pair.  After a restart the
recognizer is rebuilt from the saved model file, so an item modelled before
the restart can still be recognised.

With ``worker=True`` the recognition runs in a process of its own
(:class:`~cellctl.vision.worker.RecognitionWorker`, started by :meth:`start`,
ended by :meth:`close`): the same recognizer on the same saved model file, so
the same seed gives the same pose; a worker that dies or hangs fails that
recognition with a :class:`~cellctl.errors.RecognitionError`.  Without it, in
the caller's thread (unit tests, debugging).

Files are written to a temporary name, fsync'd and renamed, so a power cut
never leaves a half-written photo or model under the name the ledger
records.
"""

from __future__ import annotations

import os
import re
from collections import OrderedDict
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from cellctl.config.cameras import CamerasConfig
from cellctl.errors import InputError
from cellctl.supervisor.cycle import ModelFiles, Pose
from cellctl.vision.camera import PinholeCamera
from cellctl.vision.photomodel import ModelBuildSettings, PhotoModel, build_photo_model
from cellctl.vision.recognizer import Recognizer, RecognizerSettings
from cellctl.vision.worker import RecognitionWorker

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")


def _image(frame: Any) -> np.ndarray:
    """A driver Frame (``.image``) or a bare BGR array."""
    return getattr(frame, "image", frame)


def _write_atomically(path: Path, data: bytes) -> None:
    temporary = path.with_name(path.name + ".part")
    with open(temporary, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(temporary, path)


class PhotoModelVision:
    def __init__(self, cameras: CamerasConfig, background: Any, folder: str | Path, *,
                 build_settings: ModelBuildSettings | None = None,
                 recognizer_settings: RecognizerSettings | None = None,
                 seed: int = 0, keep_recognizers: int = 8,
                 belt_direction_px: tuple[float, float] = (0.0, -1.0),
                 worker: bool = False, timeout_s: float = 60.0) -> None:
        self.cameras = cameras
        self.background = _image(background)
        self.folder = Path(folder)
        self.build_settings = build_settings
        self.recognizer_settings = recognizer_settings
        self.seed = seed
        self._model_camera = PinholeCamera.from_config(cameras.model)
        self._recognizers: OrderedDict[str, Recognizer] = OrderedDict()
        self._keep = keep_recognizers
        self.belt_direction_px = belt_direction_px
        #: The recognition process (``worker=True``), or None: recognition in the caller's thread.
        self.worker = RecognitionWorker(cameras, recognizer_settings, background=self.background,
                                        timeout_s=timeout_s, keep_recognizers=keep_recognizers) if worker else None

    def start(self) -> "PhotoModelVision":
        """Start the recognition worker (it warms up meanwhile); nothing to do in process."""
        if self.worker is not None:
            self.worker.start()
        return self

    def close(self) -> None:
        """End the recognition worker (no process left behind); safe to call twice."""
        if self.worker is not None:
            self.worker.close()

    def __enter__(self) -> "PhotoModelVision":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def paths(self, item_id: str) -> ModelFiles:
        folder = self.folder / _UNSAFE.sub("_", item_id)
        return ModelFiles(folder / "photo.png", folder / "model.npz")

    def build_model(self, item_id: str, photo: Any) -> ModelFiles:
        image = _image(photo)
        files = self.paths(item_id)
        files.photo_path.parent.mkdir(parents=True, exist_ok=True)
        model = build_photo_model(self.background, image, self._model_camera,
                                  self.cameras.model.belt_distance_mm, self.build_settings)
        ok, png = cv2.imencode(".png", image)
        if not ok:
            raise InputError(f"item {item_id}: the model photo could not be encoded as PNG")
        _write_atomically(files.photo_path, png.tobytes())
        temporary = files.model_path.with_name(files.model_path.name + ".part")
        model.save(temporary)
        with open(temporary, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(temporary, files.model_path)
        if self.worker is None:
            self._remember(item_id, Recognizer(self.cameras, model, self.recognizer_settings))
        return files

    def recognize(self, item_id: str, left: Any, right: Any) -> Pose:
        if self.worker is not None:
            result = self.worker.recognize(self.paths(item_id).model_path, _image(left), _image(right),
                                           seed=self.seed)
        else:
            result = self._recognizer(item_id).recognize(_image(left), _image(right), seed=self.seed)
        return Pose(result.x_mm, result.y_mm, result.z_mm, result.theta_deg, result.fitness,
                    bool(result.found), result.elapsed_ms, scale=float(result.scale))

    def _recognizer(self, item_id: str) -> Recognizer:
        recognizer = self._recognizers.get(item_id)
        if recognizer is None:
            model = PhotoModel.load(self.paths(item_id).model_path)
            recognizer = Recognizer(self.cameras, model, self.recognizer_settings)
            self._remember(item_id, recognizer)
        return recognizer

    def belt_offset_mm(self, item_id: str) -> float:
        """Where the item's centre (the model's origin) lay along the belt when its
        photo was taken: mm downstream (+) or upstream (−) of the model camera's
        axis, on the plane of the model (belt distance − nominal thickness).
        Read from the saved model, so it holds after a restart too."""
        recognizer = self._recognizers.get(item_id)
        model = recognizer.model if recognizer is not None and hasattr(recognizer, "model") else None
        if model is None:
            model = PhotoModel.load(self.paths(item_id).model_path)
        depth_mm = model.belt_distance_mm - model.nominal_thickness_mm
        origin = self._model_camera.back_project_to_depth(np.asarray([model.origin_px], dtype=float), depth_mm)[0]
        du, dv = self.belt_direction_px  # image u, v = camera x, y (pinhole model)
        return float(origin[0] * du + origin[1] * dv)

    def forget(self, item_id: str) -> None:
        self._recognizers.pop(item_id, None)

    def _remember(self, item_id: str, recognizer: Recognizer) -> None:
        self._recognizers[item_id] = recognizer
        self._recognizers.move_to_end(item_id)
        while len(self._recognizers) > self._keep:
            self._recognizers.popitem(last=False)
