"""Camera frame replies from a hostile frame server (``sim_backends.camera.SimCamera``).

A server on 127.0.0.1 answers ``/health`` and ``/frame/<name>`` with valid
replies, mutated ones (status line, headers such as ``X-Sequence: nan``,
wrong Content-Length, over-long or too many header lines, JSON of the wrong
shape, a body that is a damaged PNG or announces a huge image), random bytes,
or a reply that stops half-way.  Allowed: a checked 8-bit BGR frame, or one of
the specific driver errors the backend documents (ProtocolError,
DeviceFaultError, DriverTimeoutError, NotConnectedError) — not the generic
DriverError the camera base class wraps unexpected exceptions in, within
the camera's timeouts.
"""

from __future__ import annotations

import json
import select
import socket
import threading
import time

import cv2
import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from cellctl.errors import DeviceFaultError, DriverTimeoutError, NotConnectedError, ProtocolError
from sim_backends.camera import SimCamera
from tests.fuzz.budget import fuzz_settings
from tests.fuzz.imagefiles import hostile_image_bytes, jpeg_with_size, png_with_size

CAMERA_ERRORS = (ProtocolError, DeviceFaultError, DriverTimeoutError, NotConnectedError)
TIMEOUT_S = 0.3
PNG = cv2.imencode(".png", np.random.default_rng(1).integers(20, 235, (12, 16, 3), dtype=np.uint8))[1].tobytes()
HEALTH = json.dumps({"cameras": ["left", "right"]}).encode()


def http_reply(body: bytes, *, status: str = "200 OK", headers: dict[str, str] | None = None) -> bytes:
    head = [f"HTTP/1.0 {status}", f"Content-Length: {len(body)}"]
    head += [f"{k}: {v}" for k, v in (headers or {}).items()]
    return ("\r\n".join(head) + "\r\n\r\n").encode("latin-1", "replace") + body


FRAME_HEADERS = {"Content-Type": "image/png", "X-Timestamp-S": "1.5", "X-Sequence": "7", "X-Exposure-S": "0.01"}


class HostileServer:
    """Answers each request with ``self.replies[kind]`` (kind: 'health' or 'frame'); then closes.

    A reply of ``None`` stalls: the connection stays silent until the server closes.
    """

    def __init__(self) -> None:
        self.replies: dict[str, bytes | None] = {"health": http_reply(HEALTH), "frame": b""}
        self._listener = socket.socket()
        self._listener.bind(("127.0.0.1", 0))
        self._listener.listen(8)
        self.url = f"http://127.0.0.1:{self._listener.getsockname()[1]}"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="cellctl-test-hostile-http", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        stalled: list[socket.socket] = []
        while not self._stop.is_set():
            if not select.select([self._listener], [], [], 0.02)[0]:
                continue
            conn, _ = self._listener.accept()
            conn.settimeout(1.0)
            request = b""
            try:
                while b"\r\n\r\n" not in request:
                    chunk = conn.recv(4096)
                    if not chunk:
                        break
                    request += chunk
            except OSError:
                pass
            kind = "health" if b"/health" in request.split(b"\r\n", 1)[0] else "frame"
            reply = self.replies[kind]
            if reply is None:
                stalled.append(conn)
                continue
            try:
                conn.sendall(reply)
            except OSError:
                pass
            conn.close()
        for conn in stalled:
            conn.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._listener.close()


@pytest.fixture
def server():
    hostile = HostileServer()
    try:
        yield hostile
    finally:
        hostile.close()


header_values = st.sampled_from(["nan", "inf", "-inf", "1e400", "", "-", "7.5", "0x10", "1,2", "\u00e9"]) | st.text(
    alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=12)
json_bodies = st.recursive(st.none() | st.booleans() | st.integers() | st.text(max_size=6),
                           lambda inner: st.lists(inner, max_size=3) | st.dictionaries(
                               st.sampled_from(["cameras", "error", "x"]), inner, max_size=2),
                           max_leaves=6).map(lambda v: json.dumps(v).encode())


@st.composite
def frame_replies(draw) -> bytes | None:
    kind = draw(st.sampled_from(["header", "drop-header", "body", "status", "length", "long-line", "many-headers",
                                 "random", "cut", "stall"]))
    headers = dict(FRAME_HEADERS)
    body = PNG
    if kind == "header":
        headers[draw(st.sampled_from(sorted(headers)))] = draw(header_values)
    elif kind == "drop-header":
        del headers[draw(st.sampled_from(sorted(headers)))]
    elif kind == "body":
        body = draw(hostile_image_bytes)
    elif kind == "status":
        code = draw(st.integers(100, 599) | st.sampled_from([0, 99, 1000]))
        return http_reply(draw(json_bodies | st.binary(max_size=40)), status=f"{code} X", headers=headers)
    elif kind == "length":
        reply = http_reply(body, headers=headers)
        return reply.replace(f"Content-Length: {len(body)}".encode(),
                             f"Content-Length: {draw(st.sampled_from([0, 1, len(body) + 100, 10**12, -5]))}".encode())
    elif kind == "long-line":
        headers["X-Padding"] = "a" * 70_000  # http.client refuses lines over 65536
    elif kind == "many-headers":
        headers.update({f"X-{i}": "1" for i in range(120)})  # ... and more than 100 headers
    elif kind == "random":
        return draw(st.binary(max_size=200))
    elif kind == "cut":
        reply = http_reply(body, headers=headers)
        return reply[: draw(st.integers(0, len(reply) - 1))]
    else:
        return None
    return http_reply(body, headers=headers)


@st.composite
def health_replies(draw) -> bytes:
    if draw(st.integers(0, 3)):  # mostly valid, so that the frame request is reached
        return http_reply(HEALTH)
    return http_reply(draw(json_bodies | st.binary(max_size=30)))


def _exercise(server: HostileServer, health: bytes, frame: bytes | None) -> None:
    server.replies = {"health": health, "frame": frame}
    camera = SimCamera("left", server.url, timeout_s=TIMEOUT_S, open_timeout_s=TIMEOUT_S)
    t0 = time.monotonic()
    try:
        camera.connect()
        got = camera.grab()
    except CAMERA_ERRORS:
        pass
    else:
        assert got.image.dtype == np.uint8 and got.image.ndim == 3 and got.image.shape[2] == 3
        assert isinstance(got.sequence, int) and np.isfinite(got.timestamp_s)
    finally:
        camera.close()
    assert time.monotonic() - t0 < 2 * TIMEOUT_S + 1.0


def test_a_valid_reply_is_a_frame(server):
    server.replies = {"health": http_reply(HEALTH), "frame": http_reply(PNG, headers=FRAME_HEADERS)}
    with SimCamera("left", server.url, timeout_s=TIMEOUT_S) as camera:
        frame = camera.grab()
    assert np.array_equal(frame.image, cv2.imdecode(np.frombuffer(PNG, np.uint8), cv2.IMREAD_COLOR))
    assert (frame.sequence, frame.timestamp_s, frame.exposure_s) == (7, 1.5, 0.01)


@fuzz_settings(80, deadline_ms=None)
@given(health_replies(), frame_replies())
@example(http_reply(HEALTH), http_reply(PNG, headers={**FRAME_HEADERS, "X-Sequence": "nan"}))  # int(nan)
@example(http_reply(HEALTH), http_reply(PNG, headers={**FRAME_HEADERS, "X-Sequence": "inf"}))  # int(inf)
@example(http_reply(b'{"cameras": 5}'), b"")  # 'left' in 5: TypeError
@example(http_reply(b'[1, 2]'), b"")  # a list has no ["cameras"] by name: TypeError
@example(http_reply(HEALTH), http_reply(png_with_size(100_000, 100_000), headers=FRAME_HEADERS))  # cv2.error
@example(http_reply(HEALTH), http_reply(jpeg_with_size(15_000, 15_000), headers=FRAME_HEADERS))  # 0.7 GB
@example(http_reply(HEALTH), http_reply(PNG, headers=FRAME_HEADERS).replace(
    f"Content-Length: {len(PNG)}".encode(), b"Content-Length: 1000000000000"))  # read() raised MemoryError
def test_hostile_replies_are_frames_or_specific_driver_errors(server, health, frame):
    _exercise(server, health, frame)
