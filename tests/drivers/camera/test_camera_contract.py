"""The Camera interface, the same tests for every backend (OpenCV on a video
file written here; the simulated camera against the frame server)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.errors import NotConnectedError, ProtocolError
from drivers.camera import Frame, StereoPair


def test_grab_returns_a_checked_bgr_frame_of_the_configured_size(backend):
    with backend.make("left", image_size=backend.image_size) as camera:
        frame = camera.grab()
    assert isinstance(frame, Frame)
    assert frame.camera == "left"
    assert frame.image.dtype == np.uint8 and frame.image.ndim == 3 and frame.image.shape[2] == 3
    assert (frame.width, frame.height) == backend.image_size
    assert frame.ok and not frame.black and not frame.frozen
    assert frame.exposure_s is None or frame.exposure_s > 0


def test_successive_frames_advance_their_sequence_and_time(backend):
    with backend.make("left") as camera:
        frames = [camera.grab() for _ in range(3)]
    sequences = [f.sequence for f in frames]
    assert sequences == sorted(sequences) and len(set(sequences)) == 3
    assert all(b.timestamp_s >= a.timestamp_s for a, b in zip(frames, frames[1:]))
    assert all(b.received_s > a.received_s for a, b in zip(frames, frames[1:]))
    # New exposures, not a re-delivered buffer.
    assert not np.array_equal(frames[0].image, frames[1].image)
    assert camera.frames_grabbed == 3


def test_a_wrong_configured_size_is_a_protocol_error(backend):
    wrong = (backend.image_size[0] + 2, backend.image_size[1])
    with backend.make("left", image_size=wrong) as camera:
        with pytest.raises(ProtocolError, match=f"expected {wrong[0]}x{wrong[1]}"):
            camera.grab()


def test_grab_on_a_closed_camera_is_not_connected_and_reopen_works(backend):
    camera = backend.make("left")
    with pytest.raises(NotConnectedError, match="closed"):
        camera.grab()
    camera.connect()
    first = camera.grab()
    camera.close()
    with pytest.raises(NotConnectedError):
        camera.grab()
    camera.connect()
    try:
        assert camera.grab().sequence > first.sequence
    finally:
        camera.close()
    camera.close()  # twice is harmless
    assert not camera.connected


def test_the_stereo_pair_grabs_both_cameras_and_reports_its_skew(backend):
    left = backend.make("left", image_size=backend.image_size)
    right = backend.make("right", image_size=backend.image_size)
    with StereoPair(left, right, max_skew_s=backend.pair_skew_bound_s) as pair:
        first = pair.grab_pair()
        second = pair.grab_pair()
    for a, b in (first, second):
        assert (a.camera, b.camera) == ("left", "right")
        assert a.ok and b.ok
    assert pair.last_skew_s is not None and 0.0 <= pair.last_skew_s <= backend.pair_skew_bound_s
    if backend.synchronized_pair:
        assert first[0].timestamp_s == first[1].timestamp_s and pair.last_skew_s == 0.0
    assert second[0].sequence > first[0].sequence and second[1].sequence > first[1].sequence


def test_frames_are_flagged_not_raised_with_the_flag_policy(backend):
    with backend.make("left", bad_frame="flag") as camera:
        frame = camera.grab()
    assert frame.ok  # a healthy source gives healthy frames under either policy
