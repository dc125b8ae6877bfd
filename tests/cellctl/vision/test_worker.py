"""The recognition worker process: warm-up, the in-process result for the same seed,
bad input, a killed or hung worker (a clear error, a fresh worker), the bounded
queue, and nothing left behind by close() (the autouse leak check too)."""

from __future__ import annotations

import os
import signal
import threading
from dataclasses import asdict

import pytest

from cellctl.errors import InputError, RecognitionError
from cellctl.supervisor.vision_adapter import PhotoModelVision
from cellctl.vision.recognizer import Recognition
from cellctl.vision.worker import RecognitionWorker

TIMINGS = ("elapsed_ms", "stage_ms")


@pytest.fixture(scope="module")
def modelled(tmp_path_factory):
    """A demo scene and its model file, saved as the cell saves it."""
    from cellctl.config.cameras import load_cameras
    from sim_backends.demo import CAMERAS_PATH, demo_items, make_case

    cameras = load_cameras(CAMERAS_PATH)
    scene = make_case(cameras, demo_items(1)[0], seed=3)
    vision = PhotoModelVision(cameras, scene.background, tmp_path_factory.mktemp("models"))
    files = vision.build_model("shirt", scene.photo)
    return cameras, scene, vision, files.model_path


@pytest.fixture
def worker(modelled):
    cameras, scene, _, _ = modelled
    with RecognitionWorker(cameras, background=scene.background) as started:
        yield started


def _alive(pid: int) -> bool:
    try:
        state = open(f"/proc/{pid}/stat").read().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _without_timings(result: Recognition) -> dict:
    values = asdict(result)
    for key in TIMINGS:
        values.pop(key)
    return values


def test_the_worker_warms_up_once_and_gives_the_in_process_result_for_the_same_seed(modelled, worker):
    _, scene, vision, model_path = modelled
    ready = worker.wait_ready()
    assert ready["pid"] == worker.pid != os.getpid()
    assert ready["warm_up_error"] == "" and ready["warm_up_ms"] > 0
    for seed in (0, 11):
        here = vision._recognizer("shirt").recognize(scene.left, scene.right, seed=seed)
        there = worker.recognize(model_path, scene.left, scene.right, seed=seed)
        assert isinstance(there, Recognition) and there.found
        assert _without_timings(there) == _without_timings(here)
        assert there.elapsed_ms > 0 and set(there.stage_ms) == set(here.stage_ms)
    assert worker.starts == 1


def test_bad_input_is_a_clear_error_and_the_worker_goes_on(modelled, worker):
    _, scene, _, model_path = modelled
    with pytest.raises(InputError, match="left image is 640x100 but cameras.yaml says 640x480"):
        worker.recognize(model_path, scene.left[:100], scene.right)
    with pytest.raises(InputError, match="right: not an 8-bit image"):
        worker.recognize(model_path, scene.left, None)
    with pytest.raises(InputError, match="model file not found"):
        worker.recognize(model_path.with_name("ghost.npz"), scene.left, scene.right)
    with pytest.raises(RecognitionError, match="cannot be sent to the recognition worker"):
        worker.recognize(model_path, scene.left, threading.Lock())
    assert worker.recognize(model_path, scene.left, scene.right).found
    assert worker.starts == 1  # the same worker throughout


def test_a_killed_worker_fails_the_request_clearly_and_is_replaced(modelled, worker):
    _, scene, _, model_path = modelled
    first = worker.wait_ready()["pid"]
    os.kill(first, signal.SIGKILL)
    with pytest.raises(RecognitionError, match=r"died \(exit code -9\).*a new one is starting"):
        worker.recognize(model_path, scene.left, scene.right)
    assert not _alive(first)
    assert worker.recognize(model_path, scene.left, scene.right).found
    assert worker.starts == 2 and worker.pid != first


def test_a_hung_worker_times_out_is_killed_and_replaced(modelled, worker):
    _, scene, _, model_path = modelled
    hung = worker.wait_ready()["pid"]
    worker.timeout_s = 1.0
    os.kill(hung, signal.SIGSTOP)  # alive, answering nothing
    with pytest.raises(RecognitionError, match="within 1 s; it was killed and a new one is starting"):
        worker.recognize(model_path, scene.left, scene.right)
    assert not _alive(hung)
    worker.timeout_s = 60.0
    assert worker.recognize(model_path, scene.left, scene.right).found
    assert worker.starts == 2


def test_callers_beyond_the_queue_are_refused_while_one_runs(modelled):
    cameras, scene, _, model_path = modelled
    with RecognitionWorker(cameras, background=scene.background, timeout_s=3.0, queue_size=0) as worker:
        os.kill(worker.wait_ready()["pid"], signal.SIGSTOP)
        errors: list[Exception] = []

        def first() -> None:
            try:
                worker.recognize(model_path, scene.left, scene.right)
            except RecognitionError as err:
                errors.append(err)

        running = threading.Thread(target=first, name="test-first-caller")
        running.start()
        try:
            while not worker._lock.locked():  # the first request holds the worker
                threading.Event().wait(0.01)
            with pytest.raises(RecognitionError, match="busy: 0 requests already wait"):
                worker.recognize(model_path, scene.left, scene.right)
        finally:
            running.join(30.0)
        assert len(errors) == 1 and "within 3 s" in str(errors[0])


def test_close_ends_the_process_and_refuses_later_requests(modelled):
    cameras, scene, _, model_path = modelled
    worker = RecognitionWorker(cameras, background=scene.background).start()
    pid = worker.pid
    worker.close()
    worker.close()
    assert not _alive(pid) and worker.pid is None
    with pytest.raises(RecognitionError, match="closed"):
        worker.recognize(model_path, scene.left, scene.right)


def test_the_recognition_switch_is_checked_by_the_config():
    from cellctl.config.cell import CycleConfig
    from cellctl.config.loader import model_from_data
    from cellctl.errors import ConfigError

    assert CycleConfig().recognition == "worker"
    assert model_from_data({"recognition": "in_process"}, CycleConfig, source="cell.yaml").recognition == "in_process"
    with pytest.raises(ConfigError, match="cell.yaml: recognition: Input should be 'worker' or 'in_process'"):
        model_from_data({"recognition": "thread"}, CycleConfig, source="cell.yaml")


PARENT = """
import sys, time
from cellctl.config.cameras import load_cameras
from cellctl.vision.worker import RecognitionWorker
if __name__ == "__main__":
    worker = RecognitionWorker(load_cameras(sys.argv[1])).start()
    print(worker.wait_ready()["pid"], flush=True)
    time.sleep(120)
"""


def test_a_worker_whose_daemon_was_killed_ends_by_itself(tmp_path):
    import subprocess
    import sys
    import time

    from sim_backends.demo import CAMERAS_PATH

    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script), str(CAMERAS_PATH)], stdout=subprocess.PIPE, text=True,
                              cwd=os.getcwd())
    try:
        pid = int(parent.stdout.readline())
        assert _alive(pid)
    finally:
        parent.kill()
        parent.wait()
        parent.stdout.close()
    deadline = time.monotonic() + 30.0
    while _alive(pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _alive(pid)  # its pipe closed with the daemon: it left its loop
