"""Frames of the cameras and the checks every frame passes.

A backend hook returns a :class:`RawFrame`; :class:`~drivers.camera.interface.Camera`
checks it (:func:`check_frame`: 8-bit BGR ``(H, W, 3)`` of the configured
size, else ProtocolError) and turns it into a :class:`Frame`.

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
the frame arrived.

>>> import numpy as np
>>> is_black(np.zeros((4, 4, 3), np.uint8)), is_black(np.full((4, 4, 3), 40, np.uint8))
(True, False)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers.errors import DeviceFaultError, ProtocolError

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


def check_frame(image: Any, *, device: str, image_size: tuple[int, int] | None) -> np.ndarray:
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
