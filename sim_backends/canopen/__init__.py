"""Simulated PA-10 servo bus: seven CiA 402 drives on a virtual bus or behind SLCAN.

>>> from sim_backends.plant import Plant
>>> from drivers.servo.config import ServoConfig
>>> with Plant() as plant:
...     service = start_servo_nodes(plant, ServoConfig(channel="doctest-servo"))
...     service.url
...     service.close()
'virtual://doctest-servo'

One thread ("cellctl-sim-servo") serves all seven nodes: it reads a frame
(virtual bus or pty), lets :class:`~sim_backends.canopen.drives.DriveSet`
answer it, and every millisecond runs the drives' time-driven part
(heartbeats, E-stop, faults, homing).  The plant must be stepping
(``plant.start()``) for the arm to move.
"""

from __future__ import annotations

import threading
import time

from drivers.servo.config import ServoConfig
from sim_backends.canopen.drives import DriveSet
from sim_backends.canopen.ports import SlcanPtyPort, VirtualPort
from sim_backends.realtime import enter_hardware_thread

TICK_REAL_S = 0.001


class SimService:
    """A running simulated servo bus; ``url`` is what the link connects to."""

    def __init__(self, plant, config: ServoConfig, transport: str) -> None:
        self.config = config
        self.plant = plant
        if transport == "virtual":
            self.port = VirtualPort(config.channel)
        elif transport == "slcan":
            self.port = SlcanPtyPort()
        else:
            raise ValueError(f"simulated servo transport must be virtual or slcan, got {transport!r}")
        self.url = self.port.url
        self.drives = DriveSet(plant, config, self.port.send)
        self._stop = threading.Event()
        self.drives.boot()
        self._thread = threading.Thread(target=self._run, name="cellctl-sim-servo", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        enter_hardware_thread(getattr(self.plant, "hardware_priority", 0))
        port, drives = self.port, self.drives
        next_tick = 0.0
        while not self._stop.is_set():
            frame = port.recv(TICK_REAL_S)
            if frame is not None:
                drives.handle(frame[0], frame[1])
            now = time.monotonic()
            if now >= next_tick:
                next_tick = now + TICK_REAL_S
                drives.tick(now)

    def send_raw(self, *args) -> None:
        """Inject raw traffic: ``(cob_id, data)`` on the virtual bus, ``(bytes)`` on the pty."""
        self.port.send_raw(*args)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.port.close()

    def __enter__(self) -> "SimService":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def start_servo_nodes(plant, config: ServoConfig | dict | None = None, *, transport: str | None = None) -> SimService:
    """Start the seven drives; ``transport`` defaults to ``config.interface``
    ("virtual" on channel ``config.channel``, or "slcan" on a fresh pty)."""
    if config is None:
        config = ServoConfig()
    elif isinstance(config, dict):
        config = ServoConfig(**config)
    return SimService(plant, config, transport or config.interface)
