"""The camera interface: ``connect()``, one ``grab()`` gives one checked
:class:`~drivers.camera.frames.Frame`, ``close()``.

Backends (``drivers.camera.opencv:OpenCVCamera`` for V4L2 devices, files and
URLs; ``sim_backends.camera:SimCamera`` for the simulated cell's frame server)
fill three small hooks; :class:`Camera` owns everything else:

- **timeouts** — every hook call runs on the camera's own worker thread
  (:mod:`drivers.camera.worker`) and the caller waits at most ``timeout_s``
  (a hung V4L2 read or a silent server gives
  :class:`~drivers.errors.DriverTimeoutError`, never a blocked caller);
- **reconnection** — a hook that raises :class:`~drivers.errors.NotConnectedError`
  marks the link down; the next ``grab()`` connects again;
- **image checks**, **black and frozen frames** — :mod:`drivers.camera.frames`;
- **logging** of every connect, close, failure and bad frame.

Life cycle: the constructor opens nothing and starts no thread;
:meth:`Camera.connect` starts the worker and opens the device;
:meth:`Camera.close` closes it and joins the worker; ``with camera:`` =
connect … close.  :class:`~drivers.camera.stereo.StereoPair` grabs the two
hand cameras as one pair.
"""

from __future__ import annotations

import threading
import time
import zlib
from abc import ABC, abstractmethod
from typing import Callable, Literal, TypeVar

import numpy as np

from drivers.camera.frames import (
    BLACK_MEAN_MAX,
    BLACK_PEAK_MAX,
    BlackFrameError,
    Frame,
    FrozenFrameError,
    RawFrame,
    check_frame,
    is_black,
)
from drivers.camera.worker import CallWorker
from drivers.errors import DriverError, InvalidArgumentError, NotConnectedError
from drivers.logs import get_logger

T = TypeVar("T")

BadFramePolicy = Literal["raise", "flag"]


class Camera(ABC):
    """A camera: ``connect()``, ``grab(timeout_s) -> Frame``, ``close()``.

    Subclasses implement :meth:`_open`, :meth:`_retrieve` and :meth:`_close`
    (and optionally :meth:`_trigger` to latch an exposure before retrieving
    it, which :class:`StereoPair` uses to minimise the skew of a pair).
    Hooks raise the :mod:`drivers.errors` driver errors; anything else they
    raise is reported as a DriverError with the cause chained.
    """

    #: Sources whose content may legitimately repeat (a still image) set this.
    repeats_content = False

    def __init__(
        self,
        name: str,
        *,
        timeout_s: float = 2.0,
        open_timeout_s: float | None = None,
        image_size: tuple[int, int] | list[int] | None = None,
        bad_frame: BadFramePolicy = "raise",
        black_mean_max: float = BLACK_MEAN_MAX,
        black_peak_max: float = BLACK_PEAK_MAX,
    ) -> None:
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be positive, got {timeout_s}")
        if bad_frame not in ("raise", "flag"):
            raise ValueError(f"bad_frame must be 'raise' or 'flag', got {bad_frame!r}")
        self.name = name
        self.timeout_s = float(timeout_s)
        self.open_timeout_s = float(open_timeout_s if open_timeout_s is not None else max(timeout_s, 5.0))
        self.image_size = tuple(image_size) if image_size is not None else None
        self.bad_frame = bad_frame
        self.black_mean_max = black_mean_max
        self.black_peak_max = black_peak_max
        self.log = get_logger(__name__, camera=name, backend=type(self).__name__)
        self._lock = threading.RLock()
        self._worker: CallWorker | None = None
        self._connected = False
        self._closed = True
        self._last: Frame | None = None
        self.frames_grabbed = 0
        self.reconnects = 0

    # -- hooks -----------------------------------------------------------
    @abstractmethod
    def _open(self) -> None:
        """Connect to the device; raise NotConnectedError when it is not there."""

    def _trigger(self) -> None:
        """Latch an exposure now (default: nothing; :meth:`_retrieve` does all)."""

    @abstractmethod
    def _retrieve(self) -> RawFrame:
        """Return the latched (or a fresh) frame."""

    @abstractmethod
    def _close(self) -> None:
        """Release the device; must not raise."""

    def _set_exposure(self, exposure_s: float) -> None:
        raise DriverError("this camera cannot set its exposure", device=self.name)

    # -- interface -------------------------------------------------------
    @property
    def connected(self) -> bool:
        return self._connected

    @property
    def last_frame(self) -> Frame | None:
        return self._last

    def connect(self) -> "Camera":
        """Start the worker and open the device; NotConnectedError if it is absent."""
        with self._lock:
            if self._worker is None:
                self._worker = CallWorker(self.name)
            self._closed = False
            if not self._connected:
                try:
                    self._call(self._open, self.open_timeout_s, "open")
                except BaseException:
                    # A first open that fails leaves nothing running; once
                    # open, a lost link is re-opened by grab() instead.
                    self.close()
                    raise
                self._connected = True
                self._last = None  # the frozen check compares frames of one connection
                self.log.info("camera_connected")
        return self

    def close(self) -> None:
        """Disconnect and stop the worker thread; safe to call twice."""
        with self._lock:
            self._closed = True
            worker, self._worker = self._worker, None
            if worker is None:
                return
            if self._connected:
                try:
                    worker.call(self._close, self.timeout_s, "close", self.name)
                except DriverError as err:
                    self.log.warning("camera_close_failed", error=str(err))
            self._connected = False
            if not worker.stop(self.timeout_s):
                self.log.warning("camera_worker_stuck")
            self.log.info("camera_closed")

    def __enter__(self) -> "Camera":
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_exposure(self, exposure_s: float) -> None:
        """Set the exposure time in seconds (backends that support it)."""
        if not (exposure_s > 0 and np.isfinite(exposure_s)):
            raise InvalidArgumentError(f"exposure_s must be a positive number of seconds, got {exposure_s}", device=self.name)
        self._ensure_connected()
        self._call(lambda: self._set_exposure(exposure_s), self.timeout_s, "set exposure")

    def grab(self, timeout_s: float | None = None) -> Frame:
        """Grab one frame within ``timeout_s`` (default: the camera's); checked."""
        timeout_s = self.timeout_s if timeout_s is None else float(timeout_s)
        with self._lock:
            self._ensure_connected()
            raw = self._call(lambda: (self._trigger(), self._retrieve())[1], timeout_s, "grab")
            return self._accept(raw)

    # -- used by StereoPair and backends ---------------------------------------------
    def _ensure_connected(self) -> None:
        if self._closed or self._worker is None:
            raise NotConnectedError("camera is closed; call connect() first", device=self.name)
        if not self._connected:
            self._call(self._open, self.open_timeout_s, "reconnect")
            self._connected = True
            self._last = None
            self.reconnects += 1
            self.log.info("camera_reconnected")

    def _call(self, fn: Callable[[], T], timeout_s: float, what: str) -> T:
        assert self._worker is not None
        try:
            return self._worker.call(fn, timeout_s, what, self.name)
        except NotConnectedError:
            self._mark_down(what)
            raise
        except DriverError:
            raise
        except Exception as err:  # a backend bug or an unexpected library error
            raise DriverError(f"{what} failed: {type(err).__name__}: {err}", device=self.name) from err

    def _mark_down(self, what: str) -> None:
        if self._connected:
            self.log.warning("camera_link_down", during=what)
        self._connected = False
        try:
            self._close()
        except Exception:  # closing a dead link must not hide the original error
            pass

    def _accept(self, raw: RawFrame) -> Frame:
        image = check_frame(raw.image, device=self.name, image_size=self.image_size)
        checksum = zlib.crc32(np.ascontiguousarray(image).data)
        last = self._last
        black = is_black(image, self.black_mean_max, self.black_peak_max)
        # Two black frames are identical by nature; report them as black only.
        frozen = last is not None and (
            raw.sequence == last.sequence
            or (
                not self.repeats_content
                and not black
                and checksum == last.checksum
                and image.shape == last.image.shape
            )
        )
        frame = Frame(
            camera=self.name,
            image=image,
            timestamp_s=float(raw.timestamp_s),
            sequence=int(raw.sequence),
            exposure_s=raw.exposure_s,
            received_s=time.monotonic(),
            black=black,
            frozen=frozen,
            checksum=checksum,
        )
        self._last = frame
        self.frames_grabbed += 1
        if frozen or black:
            what = "frozen" if frozen else "black"
            self.log.warning("camera_bad_frame", kind=what, sequence=frame.sequence)
            if self.bad_frame == "raise":
                if frozen:
                    raise FrozenFrameError(
                        f"frozen frame: sequence {frame.sequence} repeats the previous frame", device=self.name, frame=frame
                    )
                raise BlackFrameError(
                    f"black frame (sequence {frame.sequence}): no light on the sensor", device=self.name, frame=frame
                )
        return frame
