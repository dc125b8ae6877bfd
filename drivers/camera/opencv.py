"""OpenCV ``VideoCapture`` camera: a V4L2 device, a file, or a stream URL.

``source`` may be:

- a device index (``0``, ``"0"``) or a device path (``"/dev/video0"``) — V4L2;
- a video file (``.avi``, ``.mp4``, …) — played frame by frame; at its end
  it rewinds when ``loop`` is true, otherwise the camera reports
  NotConnectedError ("end of video");
- a still image file (``.png``, ``.jpg``, …) — delivered again on every grab
  (a bench-top test pattern; ``repeats_content`` is set, so only the sequence
  number is checked for a frozen frame);
- a URL (``rtsp://``, ``http://``) — whatever OpenCV's FFmpeg backend opens;
  a snapshot URL that ends after one image is fetched again on each grab.

``grab()``/``retrieve()`` map to :meth:`_trigger`/:meth:`_retrieve`, so a
:class:`~drivers.camera.stereo.StereoPair` of two OpenCV cameras latches both
exposures before decoding either.

Exposure: V4L2's ``CAP_PROP_EXPOSURE`` is in units of 100 µs when auto
exposure is off (``exposure_absolute`` of the V4L2 controls); other backends
report driver-specific units, so ``exposure_s`` is None for them.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from drivers.errors import NotConnectedError, ProtocolError
from drivers.camera.frames import RawFrame
from drivers.camera.interface import Camera

STILL_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".pgm", ".ppm"}
V4L2_EXPOSURE_UNIT_S = 100e-6  # V4L2 exposure_absolute counts 100 µs steps

try:  # OpenCV prints a WARN line for every failed open; the driver reports it instead.
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
except AttributeError:  # pragma: no cover - builds without the logging module
    pass


class OpenCVCamera(Camera):
    """A camera read through ``cv2.VideoCapture`` (see the module docstring)."""

    def __init__(self, name: str, source: str | int, *, loop: bool = True, exposure_s: float | None = None, **options) -> None:
        super().__init__(name, **options)
        self.source = source
        self.loop = loop
        self._initial_exposure_s = exposure_s
        self._capture: cv2.VideoCapture | None = None
        self._still: np.ndarray | None = None
        self._sequence = 0
        self._latched_s = 0.0
        self._latched_ok = False
        self._is_device = False
        kind = self._kind()
        self.repeats_content = kind == "still"

    def _kind(self) -> str:
        source = self.source
        if isinstance(source, int) or (isinstance(source, str) and source.isdigit()):
            return "device"
        text = str(source)
        if text.startswith("/dev/video"):
            return "device"
        if "://" in text:
            return "url"
        if Path(text).suffix.lower() in STILL_SUFFIXES:
            return "still"
        return "file"

    # -- hooks -----------------------------------------------------------
    def _open(self) -> None:
        kind = self._kind()
        source = self.source
        if kind == "still":
            path = Path(str(source))
            if not path.is_file():
                raise NotConnectedError(f"image file {path} not found", device=self.name)
            image = cv2.imread(str(path), cv2.IMREAD_COLOR)
            if image is None:
                raise NotConnectedError(f"{path}: not an image OpenCV can read", device=self.name)
            self._still = image
            return
        if kind == "file" and not Path(str(source)).is_file():
            raise NotConnectedError(f"video file {source} not found", device=self.name)
        timeout_ms = int(self.open_timeout_s * 1000)
        params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, timeout_ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, int(self.timeout_s * 1000)]
        if kind == "device":
            index = int(source) if str(source).isdigit() else str(source)
            capture = cv2.VideoCapture(index, cv2.CAP_V4L2, params)
            self._is_device = True
        else:
            capture = cv2.VideoCapture(str(source), cv2.CAP_ANY, params)
        if not capture.isOpened():
            capture.release()
            what = {"device": "no camera device", "url": "cannot open stream", "file": "cannot decode video file"}[kind]
            raise NotConnectedError(f"{what} {source!r}", device=self.name)
        if self.image_size is not None and kind == "device":
            capture.set(cv2.CAP_PROP_FRAME_WIDTH, self.image_size[0])
            capture.set(cv2.CAP_PROP_FRAME_HEIGHT, self.image_size[1])
        self._capture = capture
        if self._initial_exposure_s is not None and kind == "device":
            self._set_exposure(self._initial_exposure_s)

    def _trigger(self) -> None:
        self._latched_s = time.monotonic()
        if self._still is not None:
            self._latched_ok = True
            return
        capture = self._require()
        ok = capture.grab()
        kind = self._kind()
        if not ok and self.loop and kind == "file":
            capture.set(cv2.CAP_PROP_POS_FRAMES, 0)  # rewind a looping video
            ok = capture.grab()
        if not ok and kind == "url":
            # A snapshot URL (http://camera/snapshot.jpg) ends after one image:
            # fetch it again.  A stream that really stopped fails this too.
            self._close()
            self._open()
            ok = self._require().grab()
        if not ok:
            what = "end of video" if kind == "file" else "capture stopped delivering frames"
            raise NotConnectedError(f"{what} ({self.source})", device=self.name)
        self._latched_ok = True

    def _retrieve(self) -> RawFrame:
        if not self._latched_ok:
            raise ProtocolError("retrieve without a latched frame", device=self.name)
        self._latched_ok = False
        if self._still is not None:
            image = self._still
        else:
            ok, image = self._require().retrieve()
            if not ok or image is None:
                raise ProtocolError(f"could not decode the frame from {self.source}", device=self.name)
            if image.ndim == 2:  # a mono sensor: the interface promises BGR
                image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
        self._sequence += 1
        return RawFrame(image=image, timestamp_s=self._latched_s, sequence=self._sequence, exposure_s=self._exposure())

    def _close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None
        self._still = None

    def _set_exposure(self, exposure_s: float) -> None:
        capture = self._require()
        capture.set(cv2.CAP_PROP_AUTO_EXPOSURE, 1)  # V4L2 "manual" mode
        capture.set(cv2.CAP_PROP_EXPOSURE, exposure_s / V4L2_EXPOSURE_UNIT_S)

    # -- helpers ---------------------------------------------------------
    def _require(self) -> cv2.VideoCapture:
        if self._capture is None:
            raise NotConnectedError("capture is not open", device=self.name)
        return self._capture

    def _exposure(self) -> float | None:
        if not self._is_device or self._capture is None:
            return None
        value = self._capture.get(cv2.CAP_PROP_EXPOSURE)
        return float(value) * V4L2_EXPOSURE_UNIT_S if value > 0 else None
