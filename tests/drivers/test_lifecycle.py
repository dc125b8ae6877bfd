"""One life cycle for every driver: a constructor that opens nothing and starts
no thread, ``connect()``/``close()``, and a context manager."""

from __future__ import annotations

import threading
import uuid

import pytest

from drivers.camera.opencv import OpenCVCamera
from drivers.conveyor.config import ConveyorConfig
from drivers.conveyor.modbus import ModbusConveyor
from drivers.io.config import IOConfig
from drivers.io.modbus import ModbusDigitalIO
from drivers.servo.canopen_link import CanopenServoLink
from drivers.servo.config import ServoConfig

MAKERS = {
    "conveyor": lambda: ModbusConveyor(ConveyorConfig(url="tcp://127.0.0.1:9")),
    "io": lambda: ModbusDigitalIO(IOConfig(url="tcp://127.0.0.1:9")),
    "servo": lambda: CanopenServoLink(ServoConfig(channel=f"lifecycle-{uuid.uuid4().hex[:8]}")),
    "camera": lambda: OpenCVCamera("model", "/nonexistent/video.avi"),
}


@pytest.mark.parametrize("kind", sorted(MAKERS))
def test_the_constructor_opens_nothing_and_starts_no_thread(kind):
    before = set(threading.enumerate())
    driver = MAKERS[kind]()
    assert set(threading.enumerate()) == before
    for method in ("connect", "close", "__enter__", "__exit__"):
        assert callable(getattr(driver, method)), method
    driver.close()  # closing what never connected is fine
    driver.close()
