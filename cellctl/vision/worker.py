"""Recognition in a worker process of its own: :class:`RecognitionWorker`.

The GA and its refinement are seconds of CPU per item, much of it Python
between numpy and numba calls that holds the GIL.  Run in a thread of the
daemon they compete with the 5 ms interlock loop and the socket API for it;
in a process of their own they compete only for a core (the kernel's
scheduler, not the GIL, shares it).

Life cycle: :meth:`RecognitionWorker.start` spawns the process (the ``spawn``
start method: the daemon has threads, and a forked child would inherit their
locks held mid-call) and returns at once; the child warms up (imports, the
numba kernels loaded from their cache or compiled, one recognition of a
synthetic item on the cell's own belt background) and says it is ready.  The
first :meth:`~RecognitionWorker.recognize` waits for that, up to
``start_timeout_s``.  :meth:`~RecognitionWorker.close` asks the child to end,
then terminates and kills it: no process is left behind.  A child also ends
when its pipe closes (the daemon died).

Requests: the pair of images, copied into one block of shared memory sized for
the cameras' images (a pair pickled through the pipe took 10× as long as the
copy on the loaded 2-core machine: the child is scheduled once per socket
buffer's worth; ``bench/recognition_worker.py`` measures both, figures in
docs/servo-timing.md); an image of another size or type goes pickled with the
request, for the recognizer to refuse with its own message.  The pipe carries
the model file's path, the seed and the reply.  The child keeps the recognizers of the
last ``keep_recognizers`` model files (by path and modification time).
Replies: the :class:`~cellctl.vision.recognizer.Recognition` (pose, fitness,
found, timings), or the error the recognizer raised (an
:class:`~cellctl.errors.InputError` for a bad image or model file, as in
process).

One request runs at a time (the cycle recognises one pair at a time); at most
``queue_size`` further callers wait for it, a caller beyond that is refused.
A child that dies, or does not answer within ``timeout_s``, is killed and
replaced by a fresh one (warming up while the cycle handles the failure), and
the request fails with a :class:`~cellctl.errors.RecognitionError` that says
which.
"""

from __future__ import annotations

import multiprocessing
import multiprocessing.connection
import os
import pickle
import socket
import struct
import threading
import time
import traceback
from collections import OrderedDict
from multiprocessing import shared_memory
from pathlib import Path
from typing import Any

import numpy as np

from cellctl.config.cameras import CamerasConfig
from cellctl.errors import KNOWN_ERRORS, RecognitionError
from cellctl.logs import get_logger
from cellctl.vision.camera import PinholeCamera
from cellctl.vision.photomodel import PhotoModel, build_photo_model
from cellctl.vision.recognizer import Recognition, Recognizer, RecognizerSettings

log = get_logger("vision.worker")

# The warm-up imports numpy, OpenCV and numba and loads (or, on a fresh install,
# compiles) the kernels: seconds, or a minute on a loaded machine without a cache.
START_TIMEOUT_S = 180.0
# close(): how long the child may take to end by itself, then after SIGTERM (real s).
CLOSE_WAIT_S = 5.0
# The synthetic item of the warm-up: a four-colour square on the belt (BGR).
_WARM_COLOURS = ((40, 40, 200), (200, 60, 40), (40, 200, 220), (220, 220, 220))
_BELT_BGR = (40, 150, 60)


class RecognitionWorker:
    """A recognition process: ``start()``, ``recognize(model_path, left, right, seed)``, ``close()``."""

    def __init__(self, cameras: CamerasConfig, settings: RecognizerSettings | None = None, *,
                 background: np.ndarray | None = None, timeout_s: float = 60.0,
                 start_timeout_s: float = START_TIMEOUT_S, queue_size: int = 2, keep_recognizers: int = 8) -> None:
        self.cameras = cameras
        self.settings = settings
        self.background = background
        self.timeout_s = float(timeout_s)
        self.start_timeout_s = float(start_timeout_s)
        self.queue_size = int(queue_size)
        self.keep_recognizers = int(keep_recognizers)
        #: Workers started so far (1 after start(), +1 per restart).
        self.starts = 0
        #: The child's last warm-up: {"pid", "warm_up_ms", "warm_up_error"} once it said it is ready.
        self.ready_info: dict[str, Any] | None = None
        self._context = multiprocessing.get_context("spawn")
        self._process: Any = None
        self._conn: Any = None
        self._ready = False
        self._serial = 0
        self._lock = threading.Lock()
        self._slots = threading.BoundedSemaphore(1 + self.queue_size)
        # The hand cameras' images, (h, w, 3) BGR, one after the other in the block.
        self._shapes = tuple((size[1], size[0], 3) for size in (PinholeCamera.from_config(cameras.left).image_size,
                                                                 PinholeCamera.from_config(cameras.right).image_size))
        self._block: shared_memory.SharedMemory | None = None
        self._closed = False

    # -- life cycle ----------------------------------------------------------

    @property
    def pid(self) -> int | None:
        return self._process.pid if self._process is not None else None

    def start(self) -> "RecognitionWorker":
        """Spawn the process; it warms up while the caller goes on."""
        with self._lock:
            self._closed = False
            if self._process is None:
                self._spawn()
        return self

    def wait_ready(self, timeout_s: float | None = None) -> dict[str, Any]:
        """Block until the child has warmed up; its ready report."""
        with self._lock:
            self._ensure_ready(self.start_timeout_s if timeout_s is None else timeout_s)
            return dict(self.ready_info or {})

    def close(self) -> None:
        """End the child (asked, then SIGTERM, then SIGKILL) and join it; safe to call twice."""
        with self._lock:
            self._closed = True
            self._stop_child(ask=True)
            if self._block is not None:
                self._block.close()
                self._block.unlink()
                self._block = None

    def __enter__(self) -> "RecognitionWorker":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- requests ------------------------------------------------------------

    def recognize(self, model_path: str | Path, left: Any, right: Any, seed: int = 0) -> Recognition:
        """The recognizer's answer for one pair, computed in the child."""
        if not self._slots.acquire(blocking=False):
            raise RecognitionError(f"recognition worker busy: {self.queue_size} requests already wait for it")
        try:
            if not self._lock.acquire(timeout=self.timeout_s * (1 + self.queue_size)):
                raise RecognitionError(f"recognition worker busy for over {self.timeout_s * (1 + self.queue_size):g} s")
            try:
                return self._request(str(model_path), left, right, int(seed))
            finally:
                self._lock.release()
        finally:
            self._slots.release()

    def _request(self, model_path: str, left: Any, right: Any, seed: int) -> Recognition:
        if self._closed:
            raise RecognitionError("recognition worker is closed")
        self._ensure_ready(self.start_timeout_s)
        self._serial += 1
        serial = self._serial
        if self._fits(left, right):
            left_view, right_view = _views(self._block.buf, self._shapes)
            left_view[...] = left
            right_view[...] = right
            del left_view, right_view  # no export of the block outlives the call (close() unmaps it)
            images = None
        else:
            images = (left, right)
        try:
            payload = pickle.dumps(("recognize", serial, model_path, images, seed), protocol=pickle.HIGHEST_PROTOCOL)
        except (pickle.PicklingError, TypeError, AttributeError) as err:
            raise RecognitionError(f"the image pair cannot be sent to the recognition worker: {err}") from err
        try:
            _send_timeout(self._conn, self.timeout_s)
            self._conn.send_bytes(payload)
        except BlockingIOError as err:  # SO_SNDTIMEO: the child stopped reading
            self._replace(f"request not taken within {self.timeout_s:g} s")
            raise RecognitionError(f"the recognition worker did not take the request within {self.timeout_s:g} s; "
                                   "it was killed and a new one is starting") from err
        except OSError as err:
            self._process.join(1.0)
            code = self._process.exitcode
            self._replace(f"worker died (exit code {code}) before the request")
            raise RecognitionError(f"the recognition worker died (exit code {code}) before the request; "
                                   "a new one is starting") from err
        reply = self._receive(self.timeout_s, f"recognition of {Path(model_path).parent.name}")
        kind, got, body = reply
        if got != serial:  # only a bug in this module sends another serial
            self._replace("recognition worker answered another request")
            raise RecognitionError(f"recognition worker answered request {got}, not {serial}; a new one is starting")
        if kind == "error":
            raise body
        return body

    # -- internals (called with self._lock held) -----------------------------

    def _fits(self, left: Any, right: Any) -> bool:
        return all(isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.shape == shape
                   for image, shape in zip((left, right), self._shapes))

    def _spawn(self) -> None:
        if self._block is None:
            self._block = shared_memory.SharedMemory(create=True, size=sum(int(np.prod(s)) for s in self._shapes))
        parent, child = self._context.Pipe(duplex=True)
        process = self._context.Process(
            target=serve, name="cellctl-recognition",
            args=(child, self._block.name, self._shapes, self.cameras, self.settings, self.background,
                  self.keep_recognizers), daemon=True)
        process.start()
        child.close()  # the child's end lives in the child only: its death closes the pipe
        self._process, self._conn, self._ready = process, parent, False
        self.ready_info = None
        self.starts += 1
        log.info("recognition_worker_started", pid=process.pid, starts=self.starts)

    def _ensure_ready(self, timeout_s: float) -> None:
        if self._closed:
            raise RecognitionError("recognition worker is closed")
        if self._process is None:
            self._spawn()
        if self._ready:
            return
        kind, _, body = self._receive(timeout_s, "warm-up")
        if kind != "ready":
            self._replace(f"recognition worker sent {kind!r} before it was ready")
            raise RecognitionError(f"recognition worker sent {kind!r} before it was ready; a new one is starting")
        self._ready, self.ready_info = True, body
        log.info("recognition_worker_ready", **body)

    def _receive(self, timeout_s: float, what: str) -> tuple[str, int, Any]:
        """The child's next message; a death or a silence past ``timeout_s`` replaces the child."""
        conn, process = self._conn, self._process
        ready = multiprocessing.connection.wait([conn, process.sentinel], timeout_s)
        if conn in ready:
            try:
                return pickle.loads(conn.recv_bytes())
            except (EOFError, OSError):
                pass  # the child closed its end: it is dying, below
            except Exception as err:  # noqa: BLE001 - a reply that does not unpickle (an exception class)
                raise RecognitionError(f"{what}: the recognition worker's reply could not be read: {err}") from err
        if not ready:
            self._replace(f"{what}: no answer within {timeout_s:g} s")
            raise RecognitionError(f"{what}: the recognition worker did not answer within {timeout_s:g} s; "
                                   "it was killed and a new one is starting")
        process.join(1.0)
        code = process.exitcode
        self._replace(f"{what}: worker died (exit code {code})")
        raise RecognitionError(f"{what}: the recognition worker died (exit code {code}); a new one is starting")

    def _replace(self, reason: str) -> None:
        """Kill the child and start a fresh one (it warms up while the caller handles the failure)."""
        log.error("recognition_worker_restart", reason=reason, pid=self.pid)
        self._stop_child(ask=False)
        if not self._closed:
            self._spawn()

    def _stop_child(self, *, ask: bool) -> None:
        process, conn, ready = self._process, self._conn, self._ready
        self._process, self._conn, self._ready = None, None, False
        if process is None:
            return
        if ask and ready:  # a child still warming up reads nothing: SIGTERM ends it at once
            try:
                conn.send_bytes(pickle.dumps(("close", 0)))
            except OSError:
                pass
            process.join(CLOSE_WAIT_S)
        if process.is_alive():
            process.terminate()
            process.join(CLOSE_WAIT_S)
        if process.is_alive():
            process.kill()  # a stopped (SIGSTOP) or stuck child ignores nothing of SIGKILL
            process.join(CLOSE_WAIT_S)
        conn.close()
        process.close()


def _send_timeout(conn: Any, timeout_s: float) -> None:
    """A send to a child that stopped reading (hung, stopped) fails after ``timeout_s``
    instead of blocking once the socket's buffer is full (SO_SNDTIMEO, socket(7))."""
    seconds = max(timeout_s, 0.001)
    whole = int(seconds)
    with socket.fromfd(conn.fileno(), socket.AF_UNIX, socket.SOCK_STREAM) as duplicate:  # the same socket
        duplicate.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO,
                             struct.pack("ll", whole, int((seconds - whole) * 1e6)))


# -- the child -----------------------------------------------------------------


def _views(buffer: Any, shapes: tuple) -> tuple[np.ndarray, np.ndarray]:
    """The left and right images in the shared block."""
    first = int(np.prod(shapes[0]))
    return (np.ndarray(shapes[0], np.uint8, buffer, 0), np.ndarray(shapes[1], np.uint8, buffer, first))


def serve(conn: Any, block_name: str, shapes: tuple, cameras: CamerasConfig, settings: RecognizerSettings | None,
          background: np.ndarray | None, keep: int) -> None:
    """The worker process's main: warm up, say ready, answer requests until ``close`` or EOF."""
    from cellctl.logs import configure

    configure()
    block = shared_memory.SharedMemory(name=block_name)
    try:
        _serve(conn, _views(block.buf, shapes), cameras, settings, background, keep)
    finally:
        try:
            block.close()
        except BufferError:
            pass  # a view still exported at exit: the process unmaps it anyway


def _serve(conn: Any, shared: tuple[np.ndarray, np.ndarray], cameras: CamerasConfig,
           settings: RecognizerSettings | None, background: np.ndarray | None, keep: int) -> None:
    began = time.perf_counter()
    try:
        warm_up(cameras, settings, background)
        problem = ""
    except Exception as err:  # noqa: BLE001 - the kernels load on the first real request instead
        problem = f"{type(err).__name__}: {err}"
        log.warning("recognition_warm_up_failed", error=problem)
    _send(conn, ("ready", 0, {"pid": os.getpid(), "warm_up_ms": round((time.perf_counter() - began) * 1e3, 1),
                              "warm_up_error": problem}))
    recognizers: OrderedDict[tuple[str, int], Any] = OrderedDict()
    while True:
        try:
            message = pickle.loads(conn.recv_bytes())
        except (EOFError, OSError):
            return  # the daemon closed the pipe or died
        if message[0] == "close":
            return
        _, serial, model_path, images, seed = message
        left, right = shared if images is None else images
        try:
            recognizer = _recognizer(recognizers, keep, cameras, settings, model_path)
            reply = ("result", serial, recognizer.recognize(left, right, seed=seed))
        except KNOWN_ERRORS as err:
            reply = ("error", serial, err if _picklable(err) else RecognitionError(str(err)))
        except Exception as err:  # noqa: BLE001 - a bug: the daemon gets its name, the journal its traceback
            log.error("recognition_worker_bug", error=repr(err), traceback=traceback.format_exc())
            reply = ("error", serial, RecognitionError(f"recognition failed in the worker: {type(err).__name__}: {err}"))
        _send(conn, reply)


def _send(conn: Any, message: tuple) -> None:
    try:
        conn.send_bytes(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))
    except OSError:
        pass  # the daemon is gone; the next recv ends the loop


def _picklable(err: BaseException) -> bool:
    try:
        return isinstance(pickle.loads(pickle.dumps(err)), type(err))
    except Exception:  # noqa: BLE001 - an exception with unusual arguments
        return False


def _recognizer(cache: OrderedDict, keep: int, cameras: CamerasConfig, settings: RecognizerSettings | None,
                model_path: str) -> Any:
    """The recognizer of the model file (rebuilt when the file changed since)."""
    try:
        key = (model_path, os.stat(model_path).st_mtime_ns)
    except OSError:
        key = None  # PhotoModel.load says why (not found, unreadable)
    recognizer = cache.get(key) if key is not None else None
    if recognizer is None:
        recognizer = Recognizer(cameras, PhotoModel.load(model_path), settings)
        if key is not None:
            cache[key] = recognizer
            while len(cache) > max(1, keep):
                cache.popitem(last=False)
    if key is not None:
        cache.move_to_end(key)
    return recognizer


def warm_up(cameras: CamerasConfig, settings: RecognizerSettings | None, background: np.ndarray | None) -> None:
    """One model build and one recognition of a synthetic item: every kernel loaded or compiled.

    The item is a square of four colours on ``background`` (the cell's empty belt
    photo) or on a plain belt colour; the hand images show the empty belt, so the
    search runs every stage, the whole-box retry included."""
    model_camera = PinholeCamera.from_config(cameras.model)
    w, h = model_camera.image_size
    rng = np.random.default_rng(0)
    if background is None or background.shape != (h, w, 3):
        background = _belt((h, w), rng)
    photo = background.copy()
    side = min(w, h) // 4
    top, left = (h - side) // 2, (w - side) // 2
    half = side // 2
    for n, colour in enumerate(_WARM_COLOURS):
        r, c = top + (n // 2) * half, left + (n % 2) * half
        photo[r:r + half, c:c + half] = colour
    model = build_photo_model(background, photo, model_camera, cameras.model.belt_distance_mm)
    recognizer = Recognizer(cameras, model, settings)
    (lw, lh), (rw, rh) = recognizer.left.image_size, recognizer.right.image_size
    recognizer.recognize(_belt((lh, lw), rng), _belt((rh, rw), rng), seed=0)


def _belt(shape: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    noise = rng.normal(0.0, 3.0, (*shape, 3))
    return np.clip(np.asarray(_BELT_BGR, float) + noise, 0, 255).astype(np.uint8)


