"""Backend registry: names → ``"module:Class"``, imported lazily.

Like python-can's ``BACKENDS``: importing this module imports no fieldbus
library, and a missing optional library is reported with the extra to install.
Production code refers to simulated backends only by string, so it never
imports :mod:`sim_backends` (checked by the import-linter contract).

>>> BACKENDS["conveyor"]["modbus-tcp"]
'drivers.conveyor.modbus:ModbusConveyor'
>>> resolve("conveyor", "warp-drive")
Traceback (most recent call last):
...
drivers.errors.DriverConfigError: conveyor.backend: unknown backend 'warp-drive'; allowed: modbus-rtu, modbus-tcp, sim
"""

from __future__ import annotations

import importlib
from typing import Any

from drivers.errors import DriverConfigError

# device kind -> backend name -> "module:Class".  The "sim" entries are the
# backends that --sim selects.
BACKENDS: dict[str, dict[str, str]] = {
    "conveyor": {
        "modbus-tcp": "drivers.conveyor.modbus:ModbusConveyor",
        "modbus-rtu": "drivers.conveyor.modbus:ModbusConveyor",
        "sim": "drivers.conveyor.modbus:ModbusConveyor",
    },
    "io": {
        "modbus-tcp": "drivers.io.modbus:ModbusDigitalIO",
        "modbus-rtu": "drivers.io.modbus:ModbusDigitalIO",
        "sim": "drivers.io.modbus:ModbusDigitalIO",
    },
    "servo": {
        "canopen": "drivers.servo.canopen_link:CanopenServoLink",
        "sim": "drivers.servo.canopen_link:CanopenServoLink",
        "streamer": "drivers.servo.streamer.client:StreamerServoLink",
    },
    "camera": {
        "opencv": "drivers.camera.opencv:OpenCVCamera",
        "sim": "sim_backends.camera:SimCamera",
    },
}

# Top-level import name -> the pip extra that provides it.
EXTRAS: dict[str, str] = {
    "pymodbus": "modbus",
    "serial": "modbus",
    "can": "can",
    "canopen": "can",
    "ruckig": "can",
    "skimage": "sim",
    "prometheus_client": "metrics",
}


def resolve(kind: str, backend: str) -> type[Any]:
    """Import and return the class registered for ``kind``/``backend``."""
    try:
        table = BACKENDS[kind]
    except KeyError:
        raise DriverConfigError(f"unknown device kind {kind!r}; allowed: {', '.join(sorted(BACKENDS))}") from None
    try:
        target = table[backend]
    except KeyError:
        raise DriverConfigError(
            f"{kind}.backend: unknown backend {backend!r}; allowed: {', '.join(sorted(table))}"
        ) from None
    return load_object(target)


def load_object(target: str) -> Any:
    """Import ``"module:attr"``; a missing optional library names its extra."""
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as err:
        missing = (err.name or "").split(".")[0]
        extra = EXTRAS.get(missing)
        if extra:
            raise DriverConfigError(
                f"{target} needs the Python package {missing!r}: pip install 'cellctl[{extra}]'"
            ) from err
        raise
    try:
        return getattr(module, attr)
    except AttributeError as err:
        raise DriverConfigError(f"{target}: module has no attribute {attr!r}") from err
