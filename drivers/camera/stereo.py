"""The two hand cameras grabbed as one pair (:class:`StereoPair`)."""

from __future__ import annotations

import time
from typing import Callable

from drivers.camera.frames import Frame
from drivers.camera.interface import Camera
from drivers.errors import DriverError, DriverTimeoutError, NotConnectedError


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

    def connect(self) -> "StereoPair":
        """Connect both cameras (neither stays connected when the other fails)."""
        self.left.connect()
        try:
            self.right.connect()
        except BaseException:
            self.left.close()
            raise
        return self

    def close(self) -> None:
        self.left.close()
        self.right.close()

    def __enter__(self) -> "StereoPair":
        return self.connect()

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
                cam._ensure_connected()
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
