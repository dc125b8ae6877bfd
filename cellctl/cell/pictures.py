"""What the cameras saw of an item, drawn for people (the operator panel's current item).

Two pictures per item, drawn by :mod:`cellctl.vision.draw` (the CLI's own drawings):

- ``entry``: the model camera's photo (the file the ledger records) with the photo
  model's S_in and S_out dots (:func:`~cellctl.vision.draw.model_photo`);
- ``overlay``: the hand pair of the item's last recognition with the found model
  drawn on both images (:func:`~cellctl.vision.draw.overlay`, the picture of
  ``cellctl recognize --overlay``).

The hand pairs are not stored anywhere else: :class:`Pictures` keeps the last pair of
the last :data:`KEEP_PAIRS` items it saw recognised (an observer of the cycle's
recognitions), in memory, so after a restart only the entry picture of an older
item can be drawn.  A picture is drawn once per recognition (or photo) and then
served from a small cache: however many panels ask, the cell draws each picture
once.  Replies are JPEG, at most :data:`MAX_PICTURE_BYTES` (halved in size until
they fit), base64 in the JSON reply.
"""

from __future__ import annotations

import base64
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from cellctl.errors import CellError, SupervisorError
from cellctl.vision.camera import PinholeCamera
from cellctl.vision.draw import model_photo, overlay
from cellctl.vision.fitness import StereoScorer
from cellctl.vision.io import read_image
from cellctl.vision.model_file import PhotoModel

#: Items whose last hand pair is kept (two images each, a few MB in all).
KEEP_PAIRS = 3
#: Drawn pictures kept for the next caller.
KEEP_DRAWN = 8
#: The most bytes of one encoded picture (before base64).
MAX_PICTURE_BYTES = 1_500_000
JPEG_QUALITY = 85
KINDS = ("entry", "overlay")


@dataclass(frozen=True)
class _Seen:
    """One recognition: the pair it ran on and its answer (cellctl.supervisor.cycle.Pose)."""

    number: int
    left: np.ndarray
    right: np.ndarray
    pose: Any


class Pictures:
    """The pictures of the items the cycle works on (see the module docstring).

    ``cameras``: the hand cameras the recognizer uses (a ``CamerasConfig``);
    ``ledger``: where each item's photo and model files are recorded."""

    def __init__(self, cameras: Any, ledger: Any) -> None:
        self.cameras = cameras
        self.ledger = ledger
        self._pairs: OrderedDict[str, _Seen] = OrderedDict()
        self._drawn: OrderedDict[tuple, dict[str, Any]] = OrderedDict()
        self._seen = 0
        self._lock = threading.Lock()

    def on_cycle_event(self, kind: str, event: dict[str, Any]) -> None:
        """Observer of the cycle (``CellController.observers``): keep each recognition's pair."""
        if kind != "recognition" or event.get("left") is None or event.get("pose") is None:
            return
        with self._lock:
            self._seen += 1
            item = str(event["item"])
            self._pairs[item] = _Seen(self._seen, _image(event["left"]), _image(event["right"]), event["pose"])
            self._pairs.move_to_end(item)
            while len(self._pairs) > KEEP_PAIRS:
                self._pairs.popitem(last=False)

    def picture(self, item_id: str, kind: str) -> dict[str, Any]:
        """``{"item", "kind", "mime", "width", "height", "data"}`` (base64 JPEG), and for an
        overlay the ``pose`` it shows; SupervisorError (a refusal) when it cannot be drawn."""
        if kind not in KINDS:
            raise SupervisorError(f"picture kind must be one of {', '.join(KINDS)}, not {kind!r}")
        try:
            record = self.ledger.item(item_id)
        except CellError as err:
            raise SupervisorError(str(err)) from err
        if not record.photo_path or not record.model_path:
            raise SupervisorError(f"item {item_id} has no model photo yet (state {record.state.value})")
        with self._lock:
            seen = self._pairs.get(item_id)
        if kind == "overlay" and seen is None:
            raise SupervisorError(f"no hand pair of item {item_id}: the cell keeps the pairs of its last "
                                  f"{KEEP_PAIRS} recognised items only (none before a restart)")
        key = (item_id, kind, record.model_sha256, seen.number if kind == "overlay" else None)
        with self._lock:
            drawn = self._drawn.get(key)
        if drawn is None:
            drawn = self._draw(item_id, kind, record, seen)
            with self._lock:
                self._drawn[key] = drawn
                while len(self._drawn) > KEEP_DRAWN:
                    self._drawn.popitem(last=False)
        return drawn

    def _draw(self, item_id: str, kind: str, record: Any, seen: _Seen | None) -> dict[str, Any]:
        try:
            model = PhotoModel.load(record.model_path)
            if kind == "entry":
                image = model_photo(read_image(record.photo_path, "model photo"), model)
                extra: dict[str, Any] = {}
            elif seen is not None:
                scorer = StereoScorer(model, PinholeCamera.from_config(self.cameras.left),
                                      PinholeCamera.from_config(self.cameras.right))
                pose = seen.pose
                image = overlay(scorer, seen.left, seen.right, (pose.x_mm, pose.y_mm, pose.z_mm, pose.theta_deg),
                                pose.scale, pose.found)
                extra = {"pose": {"x_mm": pose.x_mm, "y_mm": pose.y_mm, "z_mm": pose.z_mm,
                                  "theta_deg": pose.theta_deg}, "fitness": pose.fitness, "found": pose.found}
            else:  # pragma: no cover - picture() refuses an overlay without a pair
                raise SupervisorError(f"no hand pair of item {item_id}")
        except CellError as err:
            raise SupervisorError(f"item {item_id}: {kind} picture not drawn: {err}") from err
        except cv2.error as err:
            raise SupervisorError(f"item {item_id}: {kind} picture not drawn: OpenCV failed "
                                  f"({str(err).strip().splitlines()[-1]})") from err
        data = encode_bounded(image)
        return {"item": item_id, "kind": kind, "mime": "image/jpeg", "width": image.shape[1],
                "height": image.shape[0], "data": base64.b64encode(data).decode("ascii"), **extra}


def encode_bounded(image: np.ndarray, limit: int = MAX_PICTURE_BYTES) -> bytes:
    """JPEG of ``image``, halved in size until it is at most ``limit`` bytes.

    >>> noise = np.random.default_rng(0).integers(0, 255, (400, 600, 3), dtype=np.uint8)
    >>> len(encode_bounded(noise, 40_000)) <= 40_000
    True
    """
    while True:
        ok, encoded = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
        if not ok:
            raise SupervisorError("the picture could not be encoded as JPEG")
        if encoded.size <= limit or min(image.shape[:2]) < 32:
            return encoded.tobytes()
        image = cv2.resize(image, (image.shape[1] // 2, image.shape[0] // 2), interpolation=cv2.INTER_AREA)


def _image(frame: Any) -> np.ndarray:
    """A driver Frame (``.image``) or a bare BGR array."""
    return getattr(frame, "image", frame)
