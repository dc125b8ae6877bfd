"""``cellctl sim serve`` as a subprocess: one JSON line, every service answers,
SIGTERM ends it with exit 0 and nothing left behind."""

from __future__ import annotations

import json
import os
import select
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from urllib.parse import urlparse

import cv2
import numpy as np
import pytest

from sim_backends.serve import SERVICES, _exists

REPO = Path(__file__).resolve().parents[2]
CELLCTL = Path(sys.executable).parent / "cellctl"
CONFIG = REPO / "config" / "cell.sim.yaml"


def read_json_line(process: subprocess.Popen, timeout_s: float) -> dict:
    deadline = time.monotonic() + timeout_s
    buffer = b""
    while b"\n" not in buffer:
        remaining = deadline - time.monotonic()
        if remaining <= 0 or process.poll() is not None:
            raise AssertionError(f"no JSON line (rc={process.poll()}); stderr: {process.stderr.read().decode()[-2000:]}")
        ready, _, _ = select.select([process.stdout], [], [], remaining)
        if ready:
            chunk = os.read(process.stdout.fileno(), 65536)
            if not chunk:
                continue
            buffer += chunk
    return json.loads(buffer.split(b"\n")[0])


def tcp_answers(url: str) -> bool:
    parts = urlparse(url)
    try:
        with socket.create_connection((parts.hostname, parts.port), timeout=2.0):
            return True
    except OSError:
        return False


def fetch(url: str, method: str = "GET", body: dict | None = None):
    data = json.dumps(body).encode() if body is not None else None
    request = urllib.request.Request(url, data=data, method=method, headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=30) as reply:
        return reply.status, dict(reply.headers), reply.read()


@pytest.fixture
def served(tmp_path):
    faults = tmp_path / "faults.yaml"
    faults.write_text("- {kind: camera_black, target: model}\n")
    process = subprocess.Popen(
        # --speed 0.5: the plant's stepping then needs a fraction of a CPU
        # (about 0.6 s per plant second at speed 1), so a loaded CI machine keeps up.
        [str(CELLCTL), "sim", "serve", "--config", str(CONFIG), "--speed", "0.5", "--faults", str(faults)],
        cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )
    try:
        yield process, read_json_line(process, timeout_s=60)
    finally:
        if process.poll() is None:
            process.kill()
        process.wait(timeout=10)
        process.stdout.close()
        process.stderr.close()


def test_sim_serve_serves_every_device_and_stops_cleanly_on_sigterm(served):
    process, line = served
    expected = {"cameras"} | {name for name, (starter, _, _) in SERVICES.items() if _exists(starter)}
    assert expected <= set(line), f"JSON line {line} lacks {expected - set(line)}"
    assert line["speed"] == 0.5 and line["pid"] == process.pid
    assert set(line["missing"]) == set(SERVICES) - expected

    for name in ("conveyor", "io"):
        if name in line:
            assert line[name].startswith("tcp://127.0.0.1:") and tcp_answers(line[name])
    if "servo" in line:
        assert line["servo"].startswith("slcan:///dev/pts/")
        assert Path(urlparse(line["servo"]).path).exists()

    cameras = line["cameras"]
    assert cameras.startswith("http://127.0.0.1:")
    status, headers, png = fetch(cameras + "/frame/left")
    assert status == 200 and headers["Content-Type"] == "image/png" and png[:8] == b"\x89PNG\r\n\x1a\n"
    left = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    assert left.shape == (480, 640, 3) and left.mean() > 10  # the arm starts over the belt

    # --faults FILE: the model camera is black from start-up.
    _, _, png = fetch(cameras + "/frame/model")
    assert cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR).max() == 0

    # Run-time fault injection on the faults URL: a frozen camera repeats its sequence.
    assert line["faults_url"] == cameras + "/faults"
    status, _, body = fetch(line["faults_url"], "POST", {"kind": "camera_frozen", "target": "right"})
    assert status == 200 and {"kind": "camera_frozen"}.items() <= json.loads(body)["active"][-1].items()
    first = fetch(cameras + "/frame/right")[1]["X-Sequence"]
    assert fetch(cameras + "/frame/right")[1]["X-Sequence"] == first
    fetch(line["faults_url"] + "?kind=camera_frozen", "DELETE")
    assert fetch(cameras + "/frame/right")[1]["X-Sequence"] != first

    process.send_signal(signal.SIGTERM)
    assert process.wait(timeout=20) == 0
    stderr = process.stderr.read().decode()
    assert "Traceback" not in stderr
    # Nothing left behind: every port refuses, the pty is gone.
    for name in ("conveyor", "io", "cameras"):
        if name in line:
            assert not tcp_answers(line[name]), f"{name} still answers after exit"
    if "servo" in line:
        # The kernel frees a pty a moment after its last holder exits.
        pts = Path(urlparse(line["servo"]).path)
        deadline = time.monotonic() + 3.0
        while pts.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not pts.exists(), "the servo pty outlived the server"


def test_sim_serve_stops_cleanly_on_sigint_too():
    process = subprocess.Popen(
        [str(CELLCTL), "sim", "serve", "--config", str(CONFIG)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        line = read_json_line(process, timeout_s=60)
        assert tcp_answers(line["cameras"])
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=20) == 0
        assert not tcp_answers(line["cameras"])
    finally:
        if process.poll() is None:
            process.kill()
        process.wait(timeout=10)
        process.stdout.close()
        process.stderr.close()


@pytest.mark.parametrize(
    "config_text, faults_text, message",
    [
        ("sim: {speed: -1}\n", None, "sim: speed: Input should be greater than 0"),
        ("cameras: {devices: {top: {backend: sim, source: auto}}}\n", None, "cameras: devices: unknown camera 'top'"),
        ("sim: {}\n", "- {kind: gremlins}\n", "faults.yaml: [0].kind: unknown fault kind 'gremlins'"),
        ("sim: [unclosed\n", None, "not valid YAML"),
    ],
)
def test_sim_serve_bad_configuration_is_one_line_and_exit_2(tmp_path, config_text, faults_text, message):
    config = tmp_path / "cell.yaml"
    config.write_text(config_text)
    args = [str(CELLCTL), "sim", "serve", "--config", str(config)]
    if faults_text is not None:
        (tmp_path / "faults.yaml").write_text(faults_text)
        args += ["--faults", str(tmp_path / "faults.yaml")]
    result = subprocess.run(args, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert message in result.stderr and "Traceback" not in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and result.stdout == ""


def test_a_missing_renderer_package_names_the_sim_extra(monkeypatch):
    from cellctl.cli.sim import SERVE_TARGET
    from drivers.errors import DriverConfigError
    from drivers.registry import load_object

    monkeypatch.delitem(sys.modules, "sim_backends.serve")
    monkeypatch.setitem(sys.modules, "skimage", None)  # import skimage -> ModuleNotFoundError
    with pytest.raises(DriverConfigError, match=r"needs the Python package 'skimage': pip install 'cellctl\[sim\]'"):
        load_object(SERVE_TARGET)
