"""How long the conveyor driver's keep-alive leaves the drive's communication watchdog unfed.

A driver runs the belt on the simulated drive (Modbus TCP) and makes no call of its own for
``--seconds`` real seconds; every answer the drive sends is timestamped.  The largest gap
between answers, in real and in plant seconds at each K, bounds the K at which a given
comm_timeout_s (plant seconds, as the simulated drive counts it) is safe.  Writes
docs/conveyor_keepalive.md.

    .venv/bin/python bench/conveyor_keepalive.py [--seconds 3] [--speeds 1,4,8,16]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from drivers.conveyor.config import ConveyorConfig
from drivers.conveyor.modbus import ModbusConveyor
from sim_backends.clock import SimClock
from sim_backends.modbus import start_conveyor_server
from sim_backends.plant import Plant
from sim_backends.plant.belt import Belt

OUT = Path(__file__).resolve().parent.parent / "docs" / "conveyor_keepalive.md"


def measure(speed: float, seconds: float) -> dict:
    plant = Plant(SimClock(speed=speed))
    plant.add("belt", Belt())
    plant.start()
    try:
        with start_conveyor_server(plant, ConveyorConfig(), transport="tcp") as service:
            answers: list[float] = []
            original = service.datastore.answered

            def answered() -> None:
                answers.append(time.monotonic())
                original()

            service.datastore.answered = answered
            conveyor = ModbusConveyor(ConveyorConfig(backend="modbus-tcp", url=service.url, comm_timeout_s=2.0))
            try:
                conveyor.start(100.0)
                first = len(answers)
                time.sleep(seconds)
                gaps = [b - a for a, b in zip(answers[first:], answers[first + 1:])]
                conveyor.stop()
            finally:
                conveyor.close()
            trips = plant.belt.comm_loss_trips
    finally:
        plant.stop()
    gaps.sort()
    return {"speed": speed, "answers": len(gaps) + 1, "median_s": gaps[len(gaps) // 2], "max_s": gaps[-1],
            "max_plant_s": gaps[-1] * speed, "trips": trips}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=3.0)
    parser.add_argument("--speeds", default="1,4,8,16")
    args = parser.parse_args()
    rows = [measure(float(k), args.seconds) for k in args.speeds.split(",")]
    config = ConveyorConfig()
    lines = [
        "# Conveyor keep-alive: gaps between the drive's answers while the belt runs",
        "",
        f"`{' '.join(['.venv/bin/python', 'bench/conveyor_keepalive.py', '--seconds', f'{args.seconds:g}', '--speeds', args.speeds])}`",
        f"on {time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}; keepalive_period_s {config.keepalive_period_s} s (default),",
        "no call of the driver's own during the run, simulated drive on Modbus TCP, comm_timeout_s 2.0 plant s",
        "(the `sim run` value).  Safe K for a comm_timeout_s T: T / (max gap, real s), with margin for stalls.",
        "",
        "| K | answers | median gap, real s | max gap, real s | max gap, plant s | watchdog trips |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(f"| {r['speed']:g} | {r['answers']} | {r['median_s']:.3f} | {r['max_s']:.3f} | {r['max_plant_s']:.2f} | {r['trips']} |")
    OUT.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
