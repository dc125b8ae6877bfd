"""The timeout worker of a camera: one thread that runs its hook calls.

A V4L2 read can hang and a frame server can go silent; the caller of
``grab()`` must not.  Every hook call runs on the camera's own worker thread
and the caller waits at most its timeout (DriverTimeoutError).  Started by
``Camera.connect()``, stopped by ``Camera.close()``.
"""

from __future__ import annotations

import queue
import threading
from typing import Any, Callable, TypeVar

from drivers.errors import DriverTimeoutError

T = TypeVar("T")


class CallWorker:
    """One thread that runs a camera's hook calls; callers wait with a timeout.

    A call that overruns its timeout keeps the worker busy; later calls then
    fail fast with DriverTimeoutError instead of queueing behind it.
    """

    def __init__(self, name: str) -> None:
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._busy = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"camera-{name}", daemon=True)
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
