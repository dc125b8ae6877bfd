"""The camera interface: one ``grab()`` gives one checked :class:`Frame`.

Backends (``drivers.camera.opencv:OpenCVCamera`` for V4L2 devices, files and
URLs; ``sim_backends.camera:SimCamera`` for the simulated cell's frame server)
fill three small hooks; :class:`Camera` owns everything else:

- **timeouts** — every hook call runs on the camera's own worker thread and the
  caller waits at most ``timeout_s`` (a hung V4L2 read or a silent server
  gives :class:`~drivers.errors.DriverTimeoutError`, never a blocked caller);
- **reconnection** — a hook that raises :class:`~drivers.errors.NotConnectedError`
  marks the link down; the next ``grab()`` re-opens it;
- **image checks** — the image must be 8-bit BGR ``(H, W, 3)`` of the
  configured size (else :class:`~drivers.errors.ProtocolError`);
- **black and frozen frames** — see below;
- **logging** of every open, close, failure and bad frame.

Black and frozen frames (what the supervisor acts on)
------------------------------------------------------
Every :class:`Frame` carries a ``sequence`` number from its source (the frame
server's per-camera counter, the capture's frame index) and the flags
``black`` and ``frozen``:

- ``black``: the image carries no light — mean grey level at most
  ``black_mean_max`` (default 3 of 255) and its 99.5th percentile at most
  ``black_peak_max`` (default 12).  A dark 100 lx scene is dim, not black.
- ``frozen``: the sequence number did not advance, or the image is
  byte-for-byte the previous one (a stuck driver re-delivering its buffer;
  real sensors always differ by their noise).  Sources that legitimately
  repeat content (a still test image) set ``repeats_content`` and are
  checked by sequence only.

With ``bad_frame="raise"`` (the default) ``grab()`` raises
:class:`BlackFrameError` or :class:`FrozenFrameError` — both
:class:`FrameFaultError`, a :class:`~drivers.errors.DeviceFaultError` — and
the supervisor treats them like any camera fault (retry, then hold).  With
``bad_frame="flag"`` the frame is returned with its flags set, for tools that
want to look at it.

Timestamps: ``Frame.timestamp_s`` is the source's own clock at exposure (plant
seconds for the simulated cell, host ``time.monotonic()`` at the grab for a
real camera); ``Frame.received_s`` is always host ``time.monotonic()`` when
the frame arrived.  :class:`StereoPair` grabs the two hand cameras as one pair.

>>> import numpy as np
>>> is_black(np.zeros((4, 4, 3), np.uint8)), is_black(np.full((4, 4, 3), 40, np.uint8))
(True, False)
"""

from __future__ import annotations

import queue
import threading
import time
import zlib
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import Any, Callable, Literal, TypeVar

import numpy as np

from drivers.errors import DeviceFaultError, DriverError, DriverTimeoutError, NotConnectedError, ProtocolError
from drivers.logs import get_logger

T = TypeVar("T")

BLACK_MEAN_MAX = 3.0
BLACK_PEAK_MAX = 12.0


class FrameFaultError(DeviceFaultError):
    """The camera delivered a frame that must not be used (black or frozen)."""

    def __init__(self, message: str, *, device: str | None = None, frame: "Frame | None" = None) -> None:
        self.frame = frame
        super().__init__(message, device=device)


class BlackFrameError(FrameFaultError):
    """The frame is black: lens cap, dead sensor, lamp off, or an injected fault."""


class FrozenFrameError(FrameFaultError):
    """The frame repeats the previous one: a stuck driver or camera."""


@dataclass(frozen=True)
class RawFrame:
    """What a backend hook returns; the base class turns it into a :class:`Frame`."""

    image: np.ndarray
    timestamp_s: float
    sequence: int
    exposure_s: float | None = None


@dataclass(frozen=True)
class Frame:
    """One checked image of one camera."""

    camera: str
    image: np.ndarray  # uint8 BGR, shape (height, width, 3)
    timestamp_s: float  # source clock at exposure (plant s for the sim, host monotonic otherwise)
    sequence: int  # source frame counter; equal to the previous one = frozen
    exposure_s: float | None  # None when the backend cannot tell
    received_s: float  # host time.monotonic() when the frame arrived
    black: bool = False
    frozen: bool = False
    checksum: int = field(default=0, repr=False)  # crc32 of the pixels, for the frozen check

    @property
    def ok(self) -> bool:
        """Neither black nor frozen."""
        return not (self.black or self.frozen)

    @property
    def width(self) -> int:
        return int(self.image.shape[1])

    @property
    def height(self) -> int:
        return int(self.image.shape[0])


def is_black(image: np.ndarray, mean_max: float = BLACK_MEAN_MAX, peak_max: float = BLACK_PEAK_MAX) -> bool:
    """True when ``image`` carries no light (see the module docstring)."""
    sample = image[::4, ::4]  # every 16th pixel is plenty for a global statistic
    if float(sample.mean()) > mean_max:
        return False
    return float(np.percentile(sample, 99.5)) <= peak_max


def check_image(image: Any, *, device: str, image_size: tuple[int, int] | None) -> np.ndarray:
    """Return ``image`` if it is uint8 BGR of ``image_size`` (width, height), else ProtocolError."""
    if not isinstance(image, np.ndarray):
        raise ProtocolError(f"backend returned {type(image).__name__}, not an image", device=device)
    if image.dtype != np.uint8:
        raise ProtocolError(f"image is {image.dtype}, expected 8-bit (uint8)", device=device)
    if image.ndim == 2:
        raise ProtocolError("image is single-channel, expected 3-channel BGR", device=device)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ProtocolError(f"image has shape {list(image.shape)}, expected (height, width, 3)", device=device)
    if image_size is not None and (image.shape[1], image.shape[0]) != tuple(image_size):
        raise ProtocolError(
            f"image is {image.shape[1]}x{image.shape[0]}, expected {image_size[0]}x{image_size[1]} (cameras.yaml image_size)",
            device=device,
        )
    return image


class _Worker:
    """One thread that runs a camera's hook calls; callers wait with a timeout.

    A call that overruns its timeout keeps the worker busy; later calls then
    fail fast with DriverTimeoutError instead of queueing behind it.
    """

    def __init__(self, name: str) -> None:
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._busy = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"cellctl-camera-{name}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            fn, box, done = job
            try:
                box["result"] = fn()
            except BaseException as err:  # handed to the caller, who re-raises it
                box["error"] = err
            finally:
                self._busy.clear()
                done.set()

    def call(self, fn: Callable[[], T], timeout_s: float, what: str, device: str) -> T:
        if self._busy.is_set():
            raise DriverTimeoutError(f"{what}: a previous call is still running after its timeout", device=device)
        box: dict[str, Any] = {}
        done = threading.Event()
        self._busy.set()
        self._jobs.put((fn, box, done))
        if not done.wait(timeout_s):
            raise DriverTimeoutError(f"{what}: no answer within {timeout_s:g} s", device=device)
        if "error" in box:
            raise box["error"]
        return box["result"]

    def submit(self, fn: Callable[[], T]) -> tuple[threading.Event, dict[str, Any]]:
        """Start ``fn`` without waiting; :meth:`wait` collects it."""
        box: dict[str, Any] = {}
        done = threading.Event()
        if self._busy.is_set():
            box["error"] = None
            done.set()
            return done, box
        self._busy.set()
        self._jobs.put((fn, box, done))
        return done, box

    def stop(self, timeout_s: float) -> bool:
        self._jobs.put(None)
        self._thread.join(timeout_s)
        return not self._thread.is_alive()


BadFramePolicy = Literal["raise", "flag"]


class Camera(ABC):
    """A camera: ``open()``, ``grab(timeout_s) -> Frame``, ``close()``.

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
        self._worker: _Worker | None = None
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

    def open(self) -> "Camera":
        """Start the worker and connect; NotConnectedError if the device is absent."""
        with self._lock:
            if self._worker is None:
                self._worker = _Worker(self.name)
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
                self.log.info("camera_open")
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
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def set_exposure(self, exposure_s: float) -> None:
        """Set the exposure time in seconds (backends that support it)."""
        if not (exposure_s > 0 and np.isfinite(exposure_s)):
            raise DriverError(f"exposure_s must be a positive number of seconds, got {exposure_s}", device=self.name)
        self._ensure_open()
        self._call(lambda: self._set_exposure(exposure_s), self.timeout_s, "set exposure")

    def grab(self, timeout_s: float | None = None) -> Frame:
        """Grab one frame within ``timeout_s`` (default: the camera's); checked."""
        timeout_s = self.timeout_s if timeout_s is None else float(timeout_s)
        with self._lock:
            self._ensure_open()
            raw = self._call(lambda: (self._trigger(), self._retrieve())[1], timeout_s, "grab")
            return self._accept(raw)

    # -- used by StereoPair ---------------------------------------------
    def _ensure_open(self) -> None:
        if self._closed or self._worker is None:
            raise NotConnectedError("camera is closed; call open() first", device=self.name)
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
        image = check_image(raw.image, device=self.name, image_size=self.image_size)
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


class StereoPair:
    """The two hand cameras grabbed as one pair.

    ``grab_pair()`` returns ``(left, right)``.  When both cameras support a
    synchronized pair (the simulated frame server renders both at one plant
    instant, so their timestamps are equal) that is used; otherwise both
    exposures are latched at once (``_trigger`` on both workers in parallel,
    like ``VideoCapture.grab()`` on both) and only then retrieved, so the skew
    is the trigger skew, not the decode time.  ``last_skew_s`` reports
    |t_left − t_right|; with ``max_skew_s`` a larger skew raises DriverError.
    """

    def __init__(self, left: Camera, right: Camera, *, max_skew_s: float | None = None) -> None:
        self.left = left
        self.right = right
        self.max_skew_s = max_skew_s
        self.last_skew_s: float | None = None

    def open(self) -> "StereoPair":
        self.left.open()
        try:
            self.right.open()
        except BaseException:
            self.left.close()
            raise
        return self

    def close(self) -> None:
        self.left.close()
        self.right.close()

    def __enter__(self) -> "StereoPair":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def grab_pair(self, timeout_s: float | None = None) -> tuple[Frame, Frame]:
        timeout_s = max(self.left.timeout_s, self.right.timeout_s) if timeout_s is None else float(timeout_s)
        synced = getattr(self.left, "grab_synchronized_pair", None)
        if synced is not None and type(self.left) is type(self.right):
            left, right = synced(self.right, timeout_s)
            skew = abs(left.timestamp_s - right.timestamp_s)
        else:
            left, right, skew = self._grab_two_phase(timeout_s)
        self.last_skew_s = skew
        if self.max_skew_s is not None and skew > self.max_skew_s:
            raise DriverError(
                f"stereo pair skew {skew * 1e3:.2f} ms exceeds max_skew_s {self.max_skew_s * 1e3:.2f} ms",
                device=f"{self.left.name}+{self.right.name}",
            )
        return left, right

    def _grab_two_phase(self, timeout_s: float) -> tuple[Frame, Frame, float]:
        deadline = time.monotonic() + timeout_s
        cams = (self.left, self.right)
        with self.left._lock, self.right._lock:
            for cam in cams:
                cam._ensure_open()
            stamps: list[float] = [0.0, 0.0]

            def trigger(i: int, cam: Camera) -> Callable[[], None]:
                def run() -> None:
                    cam._trigger()
                    stamps[i] = time.monotonic()

                return run

            # Both triggers are in flight before either is waited for.
            pending = [cam._worker.submit(trigger(i, cam)) for i, cam in enumerate(cams)]  # type: ignore[union-attr]
            for cam, (done, box) in zip(cams, pending):
                if not done.wait(max(0.0, deadline - time.monotonic())):
                    raise DriverTimeoutError(f"pair trigger: no answer within {timeout_s:g} s", device=cam.name)
                if "error" in box:
                    err = box["error"]
                    if err is None:
                        raise DriverTimeoutError("pair trigger: a previous call is still running", device=cam.name)
                    if isinstance(err, NotConnectedError):
                        cam._mark_down("pair trigger")
                    if isinstance(err, DriverError):
                        raise err
                    raise DriverError(f"pair trigger failed: {type(err).__name__}: {err}", device=cam.name) from err
            frames = []
            for cam in cams:
                remaining = max(0.001, deadline - time.monotonic())
                frames.append(cam._accept(cam._call(cam._retrieve, remaining, "pair retrieve")))
        return frames[0], frames[1], abs(stamps[0] - stamps[1])
