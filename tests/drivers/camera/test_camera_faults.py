"""Faults: missing devices, timeouts, closed servers, garbage replies, black and
frozen frames, reconnection.  Mocks appear only here, for the error paths."""

from __future__ import annotations

import socket
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest

from drivers.errors import (
    DeviceFaultError,
    DriverError,
    DriverTimeoutError,
    InvalidArgumentError,
    NotConnectedError,
    ProtocolError,
)
from drivers.camera import BlackFrameError, Camera, FrozenFrameError, RawFrame, StereoPair
from drivers.registry import resolve

from .conftest import noise_frames, write_video

OpenCVCamera = resolve("camera", "opencv")


# -- OpenCV backend ---------------------------------------------------------------
@pytest.mark.parametrize("source", ["/dev/video63", "63"])
def test_a_missing_v4l2_device_is_not_connected(source):
    camera = OpenCVCamera("model", source)
    with pytest.raises(NotConnectedError, match="no camera device"):
        camera.connect()
    assert not camera.connected


def test_a_missing_file_is_not_connected(tmp_path):
    with pytest.raises(NotConnectedError, match="not found"):
        OpenCVCamera("model", str(tmp_path / "absent.avi")).connect()


def test_a_file_that_is_not_a_video_is_not_connected(tmp_path):
    bogus = tmp_path / "bogus.avi"
    bogus.write_bytes(b"this is no video" * 10)
    with pytest.raises(NotConnectedError, match="cannot decode"):
        OpenCVCamera("model", str(bogus)).connect()


def test_the_end_of_a_video_without_loop_is_not_connected(tmp_path):
    path = write_video(tmp_path / "short.avi", noise_frames(2))
    with OpenCVCamera("model", str(path), loop=False) as camera:
        camera.grab(), camera.grab()
        with pytest.raises(NotConnectedError, match="end of video"):
            camera.grab()


def test_a_looping_video_rewinds_and_keeps_counting(tmp_path):
    path = write_video(tmp_path / "short.avi", noise_frames(2))
    with OpenCVCamera("model", str(path), loop=True) as camera:
        sequences = [camera.grab().sequence for _ in range(5)]
    assert sequences == [1, 2, 3, 4, 5]


def test_a_black_video_gives_black_frame_errors_or_flags(tmp_path):
    path = write_video(tmp_path / "black.avi", [np.zeros((120, 160, 3), np.uint8)] * 3)
    with OpenCVCamera("model", str(path)) as camera:
        with pytest.raises(BlackFrameError, match="black frame"):
            camera.grab()
    with OpenCVCamera("model", str(path), bad_frame="flag") as camera:
        frames = [camera.grab(), camera.grab()]
    assert all(f.black for f in frames)
    assert not any(f.frozen for f in frames)  # identical black frames are reported as black only


def test_a_video_that_repeats_its_picture_gives_frozen_frames(tmp_path):
    still = noise_frames(1)[0]
    path = write_video(tmp_path / "stuck.avi", [still] * 3, fourcc="FFV1")  # lossless: equal pixels
    with OpenCVCamera("model", str(path)) as camera:
        assert camera.grab().ok
        with pytest.raises(FrozenFrameError, match="sequence 2 repeats"):
            camera.grab()


def test_a_dark_but_lit_scene_is_not_black(tmp_path):
    rng = np.random.default_rng(1)
    dark = [np.clip(rng.normal(18, 6, (120, 160, 3)), 0, 255).astype(np.uint8) for _ in range(2)]
    with OpenCVCamera("model", str(write_video(tmp_path / "dark.avi", dark))) as camera:
        assert not camera.grab().black


def test_a_still_image_repeats_without_being_frozen(tmp_path):
    import cv2

    path = tmp_path / "pattern.png"
    cv2.imwrite(str(path), noise_frames(1)[0])
    with OpenCVCamera("model", str(path)) as camera:
        a, b = camera.grab(), camera.grab()
    assert np.array_equal(a.image, b.image) and not b.frozen and b.sequence == a.sequence + 1


# -- base class rules, with scripted backends (error paths only) --------------------
class Scripted(Camera):
    """A backend whose hook results are scripted by the test."""

    def __init__(self, name="left", script=None, **options):
        super().__init__(name, **options)
        self.script = list(script or [])
        self.opens = 0
        self.fail_open = False

    def _open(self):
        self.opens += 1
        if self.fail_open:
            raise NotConnectedError("unplugged", device=self.name)

    def _retrieve(self):
        step = self.script.pop(0)
        if isinstance(step, BaseException):
            raise step
        if callable(step):
            return step()
        return step

    def _close(self):
        pass


def lit(seed: int) -> np.ndarray:
    return noise_frames(1, (32, 24), seed)[0]


def test_a_re_delivered_buffer_is_a_frozen_frame():
    image = lit(0)
    script = [RawFrame(image, 0.0, 1), RawFrame(image.copy(), 0.1, 2), RawFrame(lit(1), 0.2, 2)]
    with Scripted(script=script) as camera:
        camera.grab()
        with pytest.raises(FrozenFrameError, match="repeats the previous frame") as caught:
            camera.grab()  # new sequence, same pixels
        assert caught.value.frame is not None and caught.value.frame.frozen
        with pytest.raises(FrozenFrameError):
            camera.grab()  # new pixels, same sequence
    assert isinstance(caught.value, DeviceFaultError)


def test_a_hung_backend_times_out_and_does_not_block_the_caller():
    release = threading.Event()

    def hang():
        release.wait(5.0)
        return RawFrame(lit(0), 0.0, 1)

    camera = Scripted(script=[hang, RawFrame(lit(1), 0.0, 2)], timeout_s=0.2).connect()
    try:
        start = time.monotonic()
        with pytest.raises(DriverTimeoutError, match="no answer within 0.2 s"):
            camera.grab()
        assert time.monotonic() - start < 1.0
        with pytest.raises(DriverTimeoutError, match="still running"):
            camera.grab()  # fails fast instead of queueing behind the hung call
        release.set()
        time.sleep(0.05)
        assert camera.grab().sequence == 2
    finally:
        release.set()
        camera.close()


def test_a_lost_link_is_reopened_by_the_next_grab():
    script = [NotConnectedError("cable pulled", device="left"), RawFrame(lit(2), 0.0, 1)]
    with Scripted(script=script) as camera:
        with pytest.raises(NotConnectedError, match="cable pulled"):
            camera.grab()
        assert not camera.connected
        assert camera.grab().sequence == 1
    assert camera.opens == 2 and camera.reconnects == 1


def test_unexpected_backend_exceptions_and_bad_images_become_driver_errors():
    script = [RuntimeError("bug"), RawFrame(np.zeros((4, 4), np.uint8), 0, 1), RawFrame(np.zeros((4, 4, 3), np.float32), 0, 2)]
    with Scripted(script=script) as camera:
        with pytest.raises(DriverError, match="RuntimeError: bug"):
            camera.grab()
        with pytest.raises(ProtocolError, match="single-channel"):
            camera.grab()
        with pytest.raises(ProtocolError, match="float32"):
            camera.grab()


def test_a_pair_skew_above_the_limit_is_an_error():
    class Slow(Scripted):
        def _trigger(self):
            time.sleep(0.05)

    left = Scripted("left", script=[RawFrame(lit(3), 0, 1)])
    right = Slow("right", script=[RawFrame(lit(4), 0, 1)])
    with StereoPair(left, right, max_skew_s=0.01) as pair:
        with pytest.raises(DriverError, match="skew .* exceeds max_skew_s"):
            pair.grab_pair()
    assert pair.last_skew_s > 0.01


# -- simulated camera against servers that misbehave ---------------------------------
SimCamera = resolve("camera", "sim")


@contextmanager
def raw_server(reply: bytes | None):
    """A loopback TCP server that answers every connection with ``reply`` (None: never answers)."""
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen()
    listener.settimeout(0.05)
    stop = threading.Event()
    held = []

    def run():
        while not stop.is_set():
            try:
                conn, _ = listener.accept()
            except (TimeoutError, OSError):
                continue
            if reply is None:
                held.append(conn)
                continue
            conn.recv(65536)
            conn.sendall(reply)
            conn.close()

    thread = threading.Thread(target=run, name="cellctl-test-raw-server")
    thread.start()
    try:
        yield f"http://127.0.0.1:{listener.getsockname()[1]}"
    finally:
        stop.set()
        thread.join()
        for conn in held:
            conn.close()
        listener.close()


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_sim_camera_with_no_server_is_not_connected():
    camera = SimCamera("left", f"http://127.0.0.1:{free_port()}")
    with pytest.raises(NotConnectedError, match="not reachable"):
        camera.connect()


@pytest.mark.parametrize(
    "reply, match",
    [
        (b"\x00\xffgarbage\r\n\r\n", "not HTTP"),
        (b"HTTP/1.0 200 OK\r\nContent-Length: 7\r\n\r\nnotjson", "not the expected JSON"),
    ],
)
def test_sim_camera_garbage_replies_are_protocol_errors(reply, match):
    with raw_server(reply) as url:
        with pytest.raises(ProtocolError, match=match):
            SimCamera("left", url).connect()


def test_sim_camera_body_that_is_not_a_png_is_a_protocol_error():
    camera = SimCamera("left", "http://127.0.0.1:9")
    with pytest.raises(ProtocolError, match="not a PNG"):
        camera._decode(b"\x89PNG broken", "frame")


def test_sim_camera_silent_server_times_out():
    with raw_server(None) as url:
        camera = SimCamera("left", url, timeout_s=0.2, open_timeout_s=0.2)
        start = time.monotonic()
        with pytest.raises(DriverTimeoutError, match="0.2 s"):
            camera.connect()
        assert time.monotonic() - start < 1.5


def test_an_impossible_exposure_is_refused_before_the_camera_is_asked():
    with Scripted() as camera:
        for bad in (0.0, -0.01, float("nan"), float("inf")):
            with pytest.raises(InvalidArgumentError, match="exposure_s must be a positive number of seconds"):
                camera.set_exposure(bad)
        with pytest.raises(DriverError, match="cannot set its exposure"):  # a valid one reaches the backend
            camera.set_exposure(0.01)
