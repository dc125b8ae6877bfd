"""Camera drivers: the :class:`~drivers.camera.interface.Camera` interface, its
frames and their checks (:mod:`drivers.camera.frames`), the timeout worker
(:mod:`drivers.camera.worker`), the stereo pair (:mod:`drivers.camera.stereo`),
the OpenCV backend and the ``cameras:`` config section."""

from drivers.camera.frames import BlackFrameError, Frame, FrameFaultError, FrozenFrameError, RawFrame
from drivers.camera.interface import Camera
from drivers.camera.stereo import StereoPair

__all__ = ["BlackFrameError", "Camera", "Frame", "FrameFaultError", "FrozenFrameError", "RawFrame", "StereoPair"]
