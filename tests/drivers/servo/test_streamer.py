"""The servo streamer process: starvation, a killed owner, takeover, the key, controlled stops.

The contract suite (test_contract.py, test_quick_stop.py) already runs over
the streamer backend; these are the streamer's own promises.  The plant's
drives (sim_backends) are the judges: their power state, error code and the
arm's true velocity.
"""

from __future__ import annotations

import json
import multiprocessing.connection
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from drivers.errors import CommandRefusedError
from drivers.servo.cia402 import PowerState
from drivers.servo.config import ServoConfig
from drivers.servo.streamer.client import StreamerServoLink
from drivers.servo.streamer.playback import FollowingErrorFault, StreamStarvedError
from drivers.servo.streamer.server import key_path

from .conftest import close_rig, make_rig


# The simulated drives run in the test process: a loaded machine stalls them (not the
# streamer), so their window (0x6065) is widened as in every simulated run
# (sim_backends.harness.configs.RELAXED_TIMEOUTS).
DRIVE_WINDOW = dict(following_error_window_rad=0.2)


@pytest.fixture
def streamer_rig():
    rig = make_rig("streamer", **DRIVE_WINDOW)
    try:
        rig.link.connect()
        yield rig
    finally:
        close_rig(rig)


def _true_velocity(rig) -> np.ndarray:
    with rig.plant.lock:
        return np.array(rig.plant.arm.velocity_rad_s, dtype=float)


def _ramp(start: np.ndarray, velocity, duration_s: float):
    """A source: start + velocity × t for ``duration_s``, then the end."""
    def source(k: int, t_s: float) -> np.ndarray:
        if t_s > duration_s:
            raise StopIteration
        return start + np.asarray(velocity, dtype=float) * t_s
    return source


def _no_drive_faulted(rig) -> bool:
    return all(drive.power_state != PowerState.FAULT for drive in rig.service.drives.drives)


def test_an_owner_that_stalls_gets_a_jerk_limited_stop_not_a_following_error(streamer_rig):
    rig, link = streamer_rig, streamer_rig.link
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    velocity = np.array([0.3, -0.3, 0.3, -0.3, 0.4, 0.4, -0.4])
    stalled = []

    def source(k, t_s):
        if t_s > 1.0 and not stalled:  # the owner stops feeding for 2 s, far past the look-ahead
            stalled.append(time.monotonic())
            time.sleep(2.0)
        return start + velocity * t_s

    link.start_stream(source)
    assert link.wait_stream(timeout_s=10.0)
    assert isinstance(link.stream_error, StreamStarvedError)
    assert "jerk-limited stop" in str(link.stream_error)
    rig.wait_for(lambda: np.all(np.abs(_true_velocity(rig)) < 1e-3), what="the arm at rest")
    assert _no_drive_faulted(rig)
    assert all(s.power_state == PowerState.OPERATION_ENABLED and s.fault_code == 0 for s in link.states().values())
    # It stopped beyond where the feed ended, not short of it (no jump back), and well inside the feed's reach.
    moved = (link.positions_rad() - start) / velocity
    assert np.all(moved > 0.9) and np.all(moved < 1.0 + link.settings.lookahead_s + 1.0)


def test_decelerate_stream_ends_the_motion_under_control_before_its_end(streamer_rig):
    rig, link = streamer_rig, streamer_rig.link
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    velocity = np.full(7, 0.3)
    link.start_stream(_ramp(start, velocity, 5.0))
    rig.wait_for(lambda: np.max(link.positions_rad() - start) > 0.1, what="the arm under way")
    assert link.stream_running
    link.decelerate_stream()
    at_request = float(np.max(link.positions_rad() - start))
    assert link.wait_stream(timeout_s=5.0)
    assert link.stream_error is None  # a requested stop is not a failure
    rig.wait_for(lambda: np.all(np.abs(_true_velocity(rig)) < 1e-3), what="the arm at rest")
    travelled = float(np.max(link.positions_rad() - start))
    # It stopped soon after the request (0.3 rad/s brakes within a few hundredths of a radian;
    # the margin is for a loaded machine), far short of the motion's end (1.5 rad).
    assert at_request <= travelled < at_request + 0.3 < 1.5
    assert _no_drive_faulted(rig)


def test_the_following_error_bound_the_owner_gives_quick_stops_the_drives(streamer_rig):
    rig, link = streamer_rig, streamer_rig.link
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    link.start_stream(lambda k, t: start + np.full(7, 0.4) * min(t, 2.0), following_error_max_rad=np.full(7, 1e-4))
    assert link.wait_stream(timeout_s=5.0)
    assert isinstance(link.stream_error, FollowingErrorFault)
    assert "following error on joint" in str(link.stream_error)
    rig.wait_for(lambda: all(s.power_state != PowerState.OPERATION_ENABLED for s in link.states().values()),
                 what="quick stop")


def test_a_peer_without_the_key_is_refused_and_the_owner_keeps_the_streamer(streamer_rig):
    link = streamer_rig.link
    with pytest.raises(multiprocessing.AuthenticationError):
        multiprocessing.connection.Client(link.settings.socket, family="AF_UNIX", authkey=b"not the key")
    assert oct(os.stat(key_path(link.settings.socket)).st_mode & 0o777) == "0o600"
    assert oct(os.stat(link.settings.socket).st_mode & 0o777) == "0o600"
    link.enable(timeout_s=5.0)
    assert all(s.power_state == PowerState.OPERATION_ENABLED for s in link.states().values())


OWNER = textwrap.dedent("""
    import json, sys, numpy as np
    from drivers.servo.config import ServoConfig
    from drivers.servo.streamer.client import StreamerServoLink
    link = StreamerServoLink(ServoConfig.model_validate(json.loads(sys.stdin.read())))
    link.connect()
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    link.start_stream(lambda k, t: start + np.full(7, 0.3) * t)   # a long move, killed half way
    print("moving", flush=True)
    link.wait_stream(60.0)
""")


def test_a_killed_owner_leaves_the_arm_stopped_and_a_new_owner_takes_over(tmp_path):
    """The daemon killed while the arm moves: the streamer stops it without a
    following error and holds it; a second live owner is refused; the next owner takes over."""
    rig = make_rig("streamer", **DRIVE_WINDOW)
    socket_path = rig.link.settings.socket
    config = rig.link.config.model_copy(update={"streamer": rig.link.settings.model_copy(update={"spawn": False})})
    streamer = subprocess.Popen([sys.executable, "-m", "drivers.servo.streamer", "--config-json", "-"],
                                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=open(tmp_path / "s.log", "wb"))
    streamer.stdin.write(config.model_copy(update={"backend": "canopen"}).model_dump_json().encode())
    streamer.stdin.close()
    owner = None
    successor = StreamerServoLink(config)
    try:
        rig.wait_for(lambda: os.path.exists(key_path(socket_path)), timeout_s=20.0, what="the streamer up")
        owner = subprocess.Popen([sys.executable, "-c", OWNER], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 stderr=open(tmp_path / "owner.log", "wb"))
        owner.stdin.write(config.model_dump_json().encode())
        owner.stdin.close()
        assert owner.stdout.readline().strip() == b"moving", (tmp_path / "owner.log").read_text()
        rig.wait_for(lambda: np.max(np.abs(_true_velocity(rig))) > 0.1, timeout_s=20.0, what="the arm moving")
        with pytest.raises(CommandRefusedError, match="one owner at a time"):
            successor.connect(timeout_s=5.0)
        successor.close()
        owner.send_signal(signal.SIGKILL)
        owner.wait(timeout=5.0)
        rig.wait_for(lambda: np.all(np.abs(_true_velocity(rig)) < 1e-3), timeout_s=5.0, what="the arm at rest")
        assert _no_drive_faulted(rig)
        assert all(drive.power_state == PowerState.OPERATION_ENABLED for drive in rig.service.drives.drives)
        successor = StreamerServoLink(config)
        successor.connect(timeout_s=10.0)
        here = successor.positions_rad()
        successor.start_stream(_ramp(here, np.full(7, -0.1), 0.5))
        assert successor.wait_stream(timeout_s=10.0)
        assert successor.stream_error is None
        assert np.allclose(successor.positions_rad(), here - 0.05, atol=5e-3)
    finally:
        successor.close()
        if owner is not None and owner.poll() is None:
            owner.kill()
            owner.wait()
        streamer.send_signal(signal.SIGTERM)
        assert streamer.wait(timeout=15.0) == 0, (tmp_path / "s.log").read_text()
        rig.link = StreamerServoLink(config)  # nothing to close: the streamer is gone
        close_rig(rig)


def test_a_second_streamer_for_the_same_socket_refuses_to_open_the_bus(streamer_rig):
    """Never two masters on one bus: the second exits 1 naming the lock, the first keeps serving."""
    link = streamer_rig.link
    config = link.config.model_copy(update={"backend": "canopen"})
    result = subprocess.run([sys.executable, "-m", "drivers.servo.streamer", "--config-json", "-"],
                            input=config.model_dump_json(), capture_output=True, text=True, timeout=60)
    assert result.returncode == 1
    assert "another servo streamer runs for" in result.stderr and "Traceback" not in result.stderr
    link.enable(timeout_s=5.0)
    assert all(s.power_state == PowerState.OPERATION_ENABLED for s in link.states().values())


def test_a_bad_configuration_is_one_line_and_exit_2():
    result = subprocess.run([sys.executable, "-m", "drivers.servo.streamer", "--config-json", "-"],
                            input=json.dumps({"period_s": -1}), capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert result.stderr.startswith("servo streamer: bad configuration: ")
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.stderr


def test_an_owner_with_no_streamer_to_reach_gets_a_clear_error(tmp_path):
    config = ServoConfig(backend="streamer", streamer={"socket": str(tmp_path / "none.sock")})
    link = StreamerServoLink(config)
    with pytest.raises(Exception, match="no servo streamer answers on .*none.sock"):
        link.connect(timeout_s=0.3)
    link.close()
