"""The servo stream under load: the cycle in the controller's process vs the streamer process.

    .venv/bin/python bench/servo_streamer_load.py [--seconds 60] [--stall-every 3] [--stall-ms 200]

The seven simulated drives and the plant run in their own process (like real
drives: they never stall with the controller) on SLCAN over a pty, 4 ms CSP.
This process plays the controller (the daemon): a thread recognises pairs
continuously (the GA of the cycle, cellctl.vision.recognizer), and every
``--stall-every`` seconds the process holds the interpreter for
``--stall-ms`` (one C call that keeps the GIL, like a long numpy or garbage
collection pause), while the arm streams a cosine move back and forth:

* ``in-process``: the CANopen link's cycle thread in this process (before);
* ``streamer``: ``backend: streamer``, the cycle in the servo streamer
  process, fed ahead of time through the shared ring (after).

Figures: the real interval between two cycles (p50 / p99 / max, and the p99
of |interval − period|), the largest following error the drives saw
(|demand − actual| in the plant, against the drives' window 0x6065), the
following-error faults (0x8611) they latched, and the streams that ended
early.  Writes the section between the markers in docs/servo-timing.md.
Goals (not asserted anywhere): p99 period error < 1 ms, no following-error fault.
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import platform
import sys
import tempfile
import threading
import time
import uuid
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from drivers.errors import DriverError  # noqa: E402
from drivers.servo.canopen_link import CanopenServoLink  # noqa: E402
from drivers.servo.config import ServoConfig  # noqa: E402
from drivers.servo.streamer.client import StreamerServoLink  # noqa: E402

OUT = REPO / "docs" / "servo-timing.md"
BEGIN, END = "<!-- servo_streamer_load: begin -->", "<!-- servo_streamer_load: end -->"
PERIOD_S = 0.004
TIMING = dict(period_s=PERIOD_S, heartbeat_timeout_s=1.0, sdo_timeout_s=1.0, connect_timeout_s=10.0)


# ------------------------------------------------------------ the drives' process
def drives(connection, channel: str, priority: int) -> None:
    """Plant + seven drives on SLCAN; samples the drives' following error every 2 ms."""
    from sim_backends.canopen import start_servo_nodes
    from sim_backends.plant import Plant

    if priority:  # the simulated drives stand for hardware: the controller's load must not starve them
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        except OSError:
            pass
    plant = Plant()
    plant.start()
    service = start_servo_nodes(plant, ServoConfig(channel=channel, **TIMING), transport="slcan")
    worst = np.zeros(7)
    stop = threading.Event()

    def sample() -> None:
        while not stop.wait(0.002):
            with plant.lock:
                arm = plant.arm
                moving = arm.fault_code == 0
                error = np.where(moving, np.abs(arm.demand_rad - arm.position_rad), 0.0)
            np.maximum(worst, error, out=worst)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    connection.send(service.url)
    while True:
        request = connection.recv()
        if request == "reset":
            worst[:] = 0.0
            with plant.lock:
                plant.arm.following_error_faults = 0
            connection.send(None)
        elif request == "stats":
            with plant.lock:
                faults = int(plant.arm.following_error_faults)
                window = float(np.min(plant.arm.following_window_rad))
            connection.send({"max_following_error_rad": worst.tolist(), "following_error_faults": faults,
                             "window_rad": window})
        else:
            break
    stop.set()
    service.close()
    plant.stop()
    connection.send(None)


# ------------------------------------------------------------------- the load
class Load:
    """Continuous recognition in a thread, and a GIL-holding stall every few seconds."""

    def __init__(self, stall_every_s: float, stall_ms: float) -> None:
        from cellctl.config.cameras import load_cameras
        from cellctl.vision.camera import PinholeCamera
        from cellctl.vision.photomodel import build_photo_model
        from cellctl.vision.recognizer import Recognizer
        from sim_backends.demo import make_case
        from sim_backends.scene import benchmark_items

        cameras = load_cameras(REPO / "config" / "cameras.yaml")
        item = benchmark_items()[0]
        case = make_case(cameras, item, seed=100)
        model = build_photo_model(case.background, case.photo, PinholeCamera.from_config(cameras.model),
                                  cameras.model.belt_distance_mm)
        self.recognizer = Recognizer(cameras, model)
        self.pair = (case.left, case.right)
        self.recognizer.recognize(*self.pair, seed=0)  # numba compiles here, not during the run
        self.stall_every_s = stall_every_s
        self.stall_n = self._calibrate(stall_ms / 1000.0)
        self.stop = threading.Event()
        self.recognitions = 0
        self.stalls = 0
        self.threads: list[threading.Thread] = []

    @staticmethod
    def _calibrate(seconds: float) -> int:
        n = 1_000_000
        while True:
            started = time.perf_counter()
            sum(range(n))  # one C call: the GIL stays held throughout
            took = time.perf_counter() - started
            if took > 0.02:
                return int(n * seconds / took)
            n *= 4

    def start(self) -> None:
        for target in (self._recognise, self._stall):
            thread = threading.Thread(target=target, daemon=True)
            thread.start()
            self.threads.append(thread)

    def _recognise(self) -> None:
        k = 0
        while not self.stop.is_set():
            self.recognizer.recognize(*self.pair, seed=k)
            k += 1
            self.recognitions += 1

    def _stall(self) -> None:
        while not self.stop.wait(self.stall_every_s):
            sum(range(self.stall_n))
            self.stalls += 1

    def close(self) -> None:
        self.stop.set()
        for thread in self.threads:
            thread.join(timeout=30)


# ------------------------------------------------------------------- the runs
def stream_for(link, seconds: float, stamps: list[float] | None) -> dict:
    """Cosine moves between two postures 0.6 rad apart per joint (2 s each) for ``seconds``;
    each leg starts where the arm is, so a leg that ended early does not make the next drift."""
    link.enable(timeout_s=5.0)
    ended_early, legs = [], 0
    deadline = time.monotonic() + seconds
    home = link.positions_rad()
    away = home + 0.6 * np.array([1, -1, 1, 1, 1, 1, 1.0])
    goal = away
    while time.monotonic() < deadline:
        start = link.positions_rad()

        def source(k, t_s, start=start, goal=goal):
            if stamps is not None:
                stamps.append(time.monotonic())
            if t_s > 2.0:
                raise StopIteration
            return start + (goal - start) * 0.5 * (1.0 - np.cos(np.pi * t_s / 2.0))

        link.start_stream(source)
        link.wait_stream(20.0)
        if link.stream_error is not None:
            ended_early.append(str(link.stream_error))
            for _ in range(10):  # a lost heartbeat comes back after a while: retry the recovery
                time.sleep(0.5)
                try:
                    link.fault_reset(timeout_s=3.0)
                    link.enable(timeout_s=5.0)
                    break
                except DriverError:
                    continue
        legs += 1
        goal = home if goal is away else away
    return {"legs": legs, "ended_early": ended_early}


def run_case(name: str, url: str, connection, seconds: float, load: Load, folder: str,
             realtime_priority: int) -> dict:
    settings = ServoConfig.from_url(url, **TIMING).model_dump(exclude={"interface", "channel"})
    stamps: list[float] | None = None
    if name == "streamer":
        settings.update(backend="streamer", streamer={"socket": f"{folder}/servo.sock", "spawn": True,
                                                      "realtime_priority": realtime_priority})
        link = StreamerServoLink(ServoConfig.from_url(url, **settings))
    else:
        stamps = []
        link = CanopenServoLink(ServoConfig.from_url(url, **settings))
    link.connect()
    try:
        connection.send("reset")
        connection.recv()
        if name == "streamer":
            link.timing(reset=True)
        started = time.monotonic()
        outcome = stream_for(link, seconds, stamps)
        outcome["seconds"] = time.monotonic() - started
        if name == "streamer":
            timing = link.timing()
            intervals = np.asarray(timing["intervals_s"])
            outcome["overruns"] = timing["overruns"]
            outcome["realtime"] = link.streamer_info.get("realtime", {})
        else:
            intervals = np.diff(np.asarray(stamps))
            intervals = intervals[intervals < 1.0]  # the pauses between two legs are not cycles of a stream
            outcome["overruns"] = link.overruns
            outcome["realtime"] = {"scheduling": "SCHED_OTHER (a thread of the controller)"}
        connection.send("stats")
        outcome.update(connection.recv())
        outcome["intervals_ms"] = intervals * 1000.0
        link.disable(timeout_s=5.0)
        return outcome
    finally:
        link.close()


def row(name: str, outcome: dict) -> str:
    ms = outcome["intervals_ms"]
    error = np.abs(ms - PERIOD_S * 1000.0)
    worst = max(outcome["max_following_error_rad"])
    return (f"| {name} | {len(ms)} | {np.median(ms):.2f} / {np.percentile(ms, 99):.2f} / {ms.max():.2f} | "
            f"{np.percentile(error, 99):.2f} | {outcome['overruns']} | {worst:.4f} / {outcome['window_rad']:.2f} | "
            f"{outcome['following_error_faults']} | {len(outcome['ended_early'])} of {outcome['legs']} | "
            f"{outcome['realtime'].get('scheduling', '')} |")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="streaming time per case")
    parser.add_argument("--stall-every", type=float, default=3.0, help="seconds between two stalls")
    parser.add_argument("--stall-ms", type=float, default=200.0, help="length of one stall")
    parser.add_argument("--realtime-priority", type=int, default=80,
                        help="SCHED_FIFO priority of the streamer and of the simulated drives (0: none; "
                             "granted to root or under LimitRTPRIO)")
    parser.add_argument("--out", type=Path, default=OUT)
    args = parser.parse_args()
    context = multiprocessing.get_context("spawn")
    parent, child = context.Pipe()
    plant = context.Process(target=drives, args=(child, f"bench-{uuid.uuid4().hex[:8]}", args.realtime_priority), daemon=True)
    plant.start()
    url = parent.recv()
    load = Load(args.stall_every, args.stall_ms)
    load.start()
    results = {}
    try:
        with tempfile.TemporaryDirectory(prefix="cellctl-bench-") as folder:
            for name in ("in-process", "streamer"):
                results[name] = run_case(name, url, parent, args.seconds, load, folder, args.realtime_priority)
                print(name, row(name, results[name]), results[name]["ended_early"][:3], flush=True)
    finally:
        load.close()
        parent.send("quit")
        parent.recv()
        plant.join(timeout=10)
    load_avg = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    lines = [
        BEGIN,
        "## Under load: the cycle in the controller's process vs the servo streamer process",
        "",
        f"Written by `bench/servo_streamer_load.py --seconds {args.seconds:g} --stall-every {args.stall_every:g} "
        f"--stall-ms {args.stall_ms:g} --realtime-priority {args.realtime_priority}` on {platform.node()} ({platform.machine()}, Python "
        f"{platform.python_version()}, {os.cpu_count()} cores), "
        f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC.  SLCAN on a pty at 4 ms; the drives and the plant in "
        "their own process (SCHED_FIFO at the same priority as the streamer: they stand for hardware).  In the controller's process meanwhile: the GA recognising one pair after another "
        f"({load.recognitions} recognitions) and a {args.stall_ms:g} ms stall holding the interpreter every "
        f"{args.stall_every:g} s ({load.stalls} stalls).  Load average at the end (1, 5, 15 min): {load_avg}.",
        "",
        "| cycle | cycles | interval median / p99 / max (ms) | p99 \\|interval − 4 ms\\| (ms) | overruns | "
        "largest following error / window 0x6065 (rad) | following-error faults (0x8611) | streams ended early | "
        "scheduling |",
        "|---|---|---|---|---|---|---|---|---|",
        row("in the controller's process (before)", results["in-process"]),
        row("servo streamer process (after)", results["streamer"]),
        "",
        "Following error: |position demand − position actual| of every joint in the simulated drives, sampled "
        "every 2 ms; the drives fault (0x8611) above their window.  Moves: 0.6 rad per joint in 2 s, a cosine profile (peak 0.47 rad/s).  A stream that ended early (a fault, a "
        "starved ring) is reset and the next leg started.",
        END,
    ]
    text = args.out.read_text() if args.out.exists() else "# Servo link timing\n"
    if BEGIN in text:
        head, _, rest = text.partition(BEGIN)
        _, _, tail = rest.partition(END)
        text = head + "\n".join(lines) + tail
    else:
        text = text.rstrip("\n") + "\n\n" + "\n".join(lines) + "\n"
    args.out.write_text(text)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
