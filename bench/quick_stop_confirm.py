"""How long the servo link takes to confirm a quick stop from the drives'
statuswords, with CAN frames lost; prints a markdown table.

    .venv/bin/python bench/quick_stop_confirm.py [--repeats 10] [--transport virtual]

Per case, ``repeats`` times: enable the seven simulated drives, inject the
frame loss, call ``quick_stop()`` and time it until it returned (confirmed)
or raised StopNotConfirmedError.  Cases: no loss; every frame lost with
probability 0.5; every frame lost for a 0.1 s window (cleared by a timer);
every frame lost until the deadline (``quick_stop_confirm_s``, 0.25 s).
Wall-clock figures of this machine, not goals.
"""

from __future__ import annotations

import argparse
import statistics
import threading
import time
import uuid

from drivers.errors import StopNotConfirmedError
from drivers.servo.canopen_link import CanopenServoLink
from drivers.servo.config import ServoConfig
from sim_backends.canopen import start_servo_nodes
from sim_backends.plant import Plant

CASES = {
    "no loss": dict(probability=0.0, window_s=None),
    "frames lost with p = 0.5": dict(probability=0.5, window_s=None),
    "every frame lost for 0.1 s": dict(probability=1.0, window_s=0.1),
    "every frame lost": dict(probability=1.0, window_s=None),
}


def measure(transport: str, probability: float, window_s: float | None, repeats: int) -> tuple[list[float], list[str]]:
    period_s = 0.004 if transport == "virtual" else 0.01
    config = ServoConfig(channel=f"bench-{uuid.uuid4().hex[:8]}", period_s=period_s, heartbeat_timeout_s=0.5,
                         master_heartbeat_s=0.05, drive_heartbeat_s=0.05)
    plant = Plant()
    plant.start()
    service = start_servo_nodes(plant, config, transport=transport)
    link = CanopenServoLink(ServoConfig.from_url(service.url, **config.model_dump(exclude={"interface", "channel"})))
    times, outcomes = [], []
    try:
        link.connect()
        for _ in range(repeats):
            plant.faults.clear()
            time.sleep(0.3)  # heartbeats settle after the previous case's loss
            link.fault_reset(timeout_s=3.0)
            link.enable(timeout_s=3.0)
            if probability:
                plant.faults.inject("can_frame_loss", probability=probability)
                while service.drives.frame_loss_probability != probability:
                    time.sleep(0.002)
            healer = threading.Timer(window_s, plant.faults.clear) if window_s else None
            started = time.monotonic()
            if healer:
                healer.start()
            try:
                link.quick_stop()
                outcomes.append("confirmed")
            except StopNotConfirmedError as err:
                outcomes.append(f"StopNotConfirmedError ({len(err.devices)} drives)")
            times.append(time.monotonic() - started)
            if healer:
                healer.join()
    finally:
        plant.faults.clear()
        link.close()
        service.close()
        plant.stop()
    return times, outcomes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--transport", choices=("virtual", "slcan"), default="virtual")
    args = parser.parse_args()
    print(f"| failure injected ({args.transport}, {args.repeats} runs) | outcome | time to outcome, median / max (ms) |")
    print("|---|---|---|")
    for name, case in CASES.items():
        times, outcomes = measure(args.transport, case["probability"], case["window_s"], args.repeats)
        kinds = ", ".join(f"{outcomes.count(o)}× {o}" for o in sorted(set(outcomes)))
        print(f"| {name} | {kinds} | {statistics.median(times) * 1000:.1f} / {max(times) * 1000:.1f} |")


if __name__ == "__main__":
    main()
