"""The daemon's interlock loop and API latency while it recognises continuously:
recognition in the daemon's own thread against the recognition worker process.

Run from the repository root (about 3 × --rounds × --seconds s plus a minute; the
figures go into docs/servo-timing.md by hand, under "Recognition in its own process"):

    .venv/bin/python bench/recognition_worker.py [--seconds 8] [--rounds 2]

In this process, as in the daemon: the 5 ms interlock loop (the interval between
its input reads is measured), the socket API (a real ControlServer on a dry-run
cell; a client in another process sends ``status`` every 20 ms and times the
reply), the daemon's switch interval, and a thread that recognises one rendered
pair after another, either itself (``in_process``) or through
:class:`~cellctl.vision.worker.RecognitionWorker` (``worker``).  ``idle``: no
recognition.  The cases alternate, round after round, so that a change in the
shared machine's load shows as a spread between rounds.  Then the image pair's transport to a child process, pickled over
the pipe against a copy into shared memory plus a short message.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import platform
import subprocess
import sys
import tempfile
import threading
import time
from multiprocessing import get_context, shared_memory
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from cellctl.cell.controller import SWITCH_INTERVAL_S, CellController  # noqa: E402
from cellctl.config.cameras import load_cameras  # noqa: E402
from cellctl.daemon.audit import AuditLog  # noqa: E402
from cellctl.daemon.controller import ApiController  # noqa: E402
from cellctl.daemon.server import ControlServer  # noqa: E402
from cellctl.supervisor.interlocks import InterlockConfig, InterlockLogic, InterlockLoop, IoSnapshot  # noqa: E402
from cellctl.supervisor.packml import PackMLMachine, State  # noqa: E402
from cellctl.supervisor.vision_adapter import PhotoModelVision  # noqa: E402
from cellctl.vision.worker import RecognitionWorker  # noqa: E402
from sim_backends.demo import CAMERAS_PATH, demo_items, make_case  # noqa: E402

OK = IoSnapshot(True, True, True, False)
CLIENT = """
import json, sys, time
from cellctl.daemon.client import ControlClient
path, seconds = sys.argv[1], float(sys.argv[2])
with ControlClient(path) as client:
    client.request({"cmd": "status"})
    times, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        began = time.perf_counter()
        assert client.request({"cmd": "status"})["ok"]
        times.append(time.perf_counter() - began)
        time.sleep(0.02)
print(json.dumps(times))
"""


def percentiles(values: list[float]) -> str:
    ordered = sorted(values)
    at = [ordered[min(len(ordered) - 1, int(round(q * (len(ordered) - 1))))] * 1e3 for q in (0.5, 0.99)]
    return f"{at[0]:.2f} / {at[1]:.2f} / {ordered[-1] * 1e3:.2f}"


def run_case(name: str, seconds: float, folder: Path, recognize) -> dict:
    """The interlock loop, the API and (unless ``recognize`` is None) a recognising thread."""
    reads: list[float] = []

    def read_inputs() -> IoSnapshot:
        reads.append(time.perf_counter())
        return OK

    machine = PackMLMachine(initial=State.EXECUTE)
    loop = InterlockLoop(machine, InterlockLogic(InterlockConfig(period_s=0.005)), read_inputs)
    cell = CellController(None, None, cycle=False)
    server = ControlServer(folder / f"{name}.sock", ApiController(cell), AuditLog(folder / f"{name}.audit.jsonl"))
    stop, done = threading.Event(), []

    def recognise() -> None:
        seed = 0
        while not stop.is_set():
            began = time.perf_counter()
            recognize(seed)
            done.append(time.perf_counter() - began)
            seed += 1

    worker = threading.Thread(target=recognise, name="bench-recognition") if recognize is not None else None
    server.start()
    try:
        with loop:
            if worker is not None:
                worker.start()
            client = subprocess.run([sys.executable, "-c", CLIENT, str(server.path), str(seconds)], cwd=REPO,
                                    capture_output=True, text=True, timeout=seconds + 120, check=True)
            stop.set()
            if worker is not None:
                worker.join()
    finally:
        stop.set()
        server.close()
        cell.close()
    intervals = np.diff(reads).tolist()
    api = json.loads(client.stdout)
    return {"name": name, "interval": percentiles(intervals), "late": sum(1 for i in intervals if i > 0.010),
            "overruns": loop.stats.overruns, "api": percentiles(api), "requests": len(api),
            "recognitions": len(done), "recognition": f"{np.median(done) * 1e3:.0f}" if done else "-"}


def _echo(conn, name: str | None, shapes) -> None:
    """Child of the transport bench: take a pair, answer with its byte sum's first element."""
    block = shared_memory.SharedMemory(name=name) if name else None
    left = right = None
    try:
        while True:
            message = conn.recv_bytes()
            if message == b"end":
                return
            if block is None:
                left, right = pickle.loads(message)
            else:
                size = int(np.prod(shapes[0]))
                left = np.ndarray(shapes[0], np.uint8, block.buf[:size])
                right = np.ndarray(shapes[1], np.uint8, block.buf[size:2 * size])
            conn.send_bytes(bytes([int(left[0, 0, 0] ^ right[-1, -1, -1])]))
    finally:
        if block is not None:
            del left, right
            block.close()


def transport(left: np.ndarray, right: np.ndarray, count: int) -> dict[str, str]:
    """Round trip of the pair to a spawned child: pickled over the pipe, or through shared memory."""
    context, out = get_context("spawn"), {}
    for kind in ("pickle", "shared memory"):
        block = shared_memory.SharedMemory(create=True, size=left.nbytes + right.nbytes) if kind != "pickle" else None
        parent, child = context.Pipe()
        process = context.Process(target=_echo, args=(child, block.name if block else None,
                                                      (left.shape, right.shape)))
        process.start()
        times = []
        try:
            for n in range(count + 5):
                began = time.perf_counter()
                if block is None:
                    parent.send_bytes(pickle.dumps((left, right), protocol=pickle.HIGHEST_PROTOCOL))
                else:
                    block.buf[:left.nbytes] = left.tobytes()
                    block.buf[left.nbytes:left.nbytes + right.nbytes] = right.tobytes()
                    parent.send_bytes(b"go")
                parent.recv_bytes()
                if n >= 5:
                    times.append(time.perf_counter() - began)
            parent.send_bytes(b"end")
            process.join(10)
        finally:
            if process.is_alive():
                process.kill()
                process.join()
            if block is not None:
                block.close()
                block.unlink()
        out[kind] = percentiles(times)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    sys.setswitchinterval(SWITCH_INTERVAL_S)  # as the daemon sets it
    cameras = load_cameras(CAMERAS_PATH)
    scene = make_case(cameras, demo_items(1)[0], seed=3)
    rows = []
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        vision = PhotoModelVision(cameras, scene.background, folder / "models")
        model_path = vision.build_model("item", scene.photo).model_path
        recognizer = vision._recognizer("item")
        recognizer.recognize(scene.left, scene.right)  # numba's kernels loaded before the clock runs
        with RecognitionWorker(cameras, background=scene.background) as worker:
            ready = worker.wait_ready()
            for _ in range(args.rounds):
                rows.append(run_case("idle", args.seconds, folder, None))
                rows.append(run_case("in_process", args.seconds, folder,
                                     lambda seed: recognizer.recognize(scene.left, scene.right, seed=seed)))
                rows.append(run_case("worker", args.seconds, folder,
                                     lambda seed: worker.recognize(model_path, scene.left, scene.right, seed=seed)))
    moved = transport(scene.left, scene.right, 100)
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    lines = [
        f"`bench/recognition_worker.py --seconds {args.seconds:g} --rounds {args.rounds}` on {platform.node()} ({platform.machine()}, "
        f"{os.cpu_count()} CPUs, Python {platform.python_version()}), {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; "
        f"load average at the end (1, 5, 15 min): {load}.  Worker warm-up {ready['warm_up_ms']:.0f} ms.",
        "",
        "| recognition | interlock read interval median / p99 / max (ms) | intervals > 10 ms | overruns | "
        "API `status` reply median / p99 / max (ms) | requests | recognitions | median per pair (ms) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['name']} | {r['interval']} | {r['late']} | {r['overruns']} | {r['api']} | "
                     f"{r['requests']} | {r['recognitions']} | {r['recognition']} |")
    lines += ["", f"The pair ({scene.left.shape[1]}×{scene.left.shape[0]} BGR, two images) to a child process and "
              "a one-byte answer back, median / p99 / max (ms) of 100: "
              + "; ".join(f"{kind} {value}" for kind, value in moved.items()) + "."]
    print("\n".join(lines))


if __name__ == "__main__":
    main()
