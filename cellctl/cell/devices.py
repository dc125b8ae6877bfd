"""The cell's drivers, built from the cell configuration through the backend
registry (``drivers.registry.resolve``): conveyor, I/O coupler, servo link,
model camera and hand stereo pair.

:func:`build_devices` builds them (not yet connected); :meth:`CellDevices.open`
opens every link and proves it with one request (conveyor status, I/O
inputs, servo first feedback, cameras opened), so the daemon's ``READY=1``
means "every driver is connected".  Without cameras (``cameras=False``, the
devices-only cell) or without the servo link (``servo=False``) those fields
are None.

``urls`` (the JSON line of ``cellctl sim serve``: ``conveyor``, ``io``,
``servo``, ``cameras``) overrides the addresses in the file, so the
real-protocol drivers reach the simulated devices wherever they bound.

The safe state of the outputs (:meth:`CellDevices.outputs_safe`) keeps a held
item held: the valves of pads whose vacuum switch reports an item, and the
compressor that feeds them, stay on (dropping an item is not safe; the same
rule as the E-stop's).
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any

from cellctl.config.cell import CellConfig
from cellctl.errors import KNOWN_ERRORS, ConfigError
from cellctl.logs import get_logger
from drivers.camera.factory import make_cameras
from drivers.registry import resolve
from drivers.servo.config import ServoConfig

log = get_logger("cell.devices")

class ScaledClock:
    """``now()`` in plant seconds: K × real time (the simulated plant's rate).

    The servo link samples its trajectories on this clock, so a plant running
    K times faster than real time gets its setpoints at the right plant time.

    >>> clock = ScaledClock(10.0); a = clock.now(); time.sleep(0.01); 0.05 < clock.now() - a < 1.0
    True
    """

    def __init__(self, speed: float = 1.0) -> None:
        if not speed > 0:
            raise ConfigError(f"clock speed must be positive, got {speed}")
        self.speed = float(speed)
        self._origin = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._origin) * self.speed


@dataclass
class CellDevices:
    """The drivers of one cell; ``servo``, ``model_camera`` and ``stereo`` may be None."""

    conveyor: Any
    io: Any
    servo: Any = None
    model_camera: Any = None
    stereo: Any = None
    clock: Any = field(default_factory=ScaledClock)

    @property
    def names(self) -> list[str]:
        """The connected device kinds, for ``status``."""
        return ["conveyor", "io"] + (["servo"] if self.servo is not None else [])

    @property
    def has_cameras(self) -> bool:
        return self.model_camera is not None and self.stereo is not None

    def open(self, *, connect_timeout_s: float | None = None) -> "CellDevices":
        """Open and prove every link: conveyor status, I/O inputs, servo feedback, cameras.

        Raises the first DriverError; the caller closes what was opened (:meth:`close`)."""
        self.conveyor.status()  # NotConnectedError/DriverTimeoutError when the drive does not answer
        self.io.read_inputs()
        if self.servo is not None:
            self.servo.connect(connect_timeout_s)
        if self.has_cameras:
            self.model_camera.connect()
            self.stereo.connect()
        log.info("devices_connected", devices=self.names, cameras=self.has_cameras)
        return self

    def outputs_safe(self) -> None:
        """Every output to its safe state, but the valves (and compressor) of a held item."""
        try:
            vacuum = self.io.read_inputs().vacuum
        except Exception as err:  # cannot tell: keep the valves as they are
            log.error("vacuum_unreadable_valves_kept", error=str(err))
            vacuum = (True,) * 4
        keep = [f"valve_{pad}" for pad, on in enumerate(vacuum, start=1) if on]
        if keep:
            keep.append("compressor")
            log.warning("safe_state_keeps_held_item", outputs=keep)
        self.io.safe_state(keep=keep)

    def read_io(self) -> dict[str, Any]:
        """Outputs and inputs of the coupler, as the control API returns them."""
        inputs = self.io.read_inputs()
        data = asdict(inputs)
        data["vacuum"] = list(data["vacuum"])
        data["signals"] = dict(inputs.signals)
        return {"outputs": self.io.read_outputs(), "inputs": data}

    def close(self) -> None:
        """Close everything, the servo link first (drives hold, brakes by the drives)."""
        for name in ("servo", "stereo", "model_camera", "io", "conveyor"):
            device = getattr(self, name)
            if device is None:
                continue
            try:
                device.close()
            except Exception as err:  # keep closing the others
                log.error("device_close_failed", device=name, error=f"{type(err).__name__}: {err}")


def build_devices(config: CellConfig, urls: dict[str, str] | None = None, *, speed: float = 1.0,
                  cameras: bool = True, servo: bool = True) -> CellDevices:
    """Not yet opened drivers for the devices of ``config``; see the module docstring."""
    urls = urls or {}
    clock = ScaledClock(speed)
    conveyor_config = config.conveyor.model_copy(update={"url": urls["conveyor"]}) if "conveyor" in urls else config.conveyor
    io_config = config.io.model_copy(update={"url": urls["io"]}) if "io" in urls else config.io
    servo_config = config.servo
    if servo and "servo" in urls:
        servo_config = ServoConfig.from_url(urls["servo"], **config.servo.model_dump(exclude={"interface", "channel"}))
    elif servo and servo_config.channel == "auto":
        raise ConfigError("servo.channel: 'auto' needs the URL that `cellctl sim serve` prints as \"servo\" "
                          "(on a cell, give the adapter, e.g. /dev/cellctl-slcan or can0)")
    built: dict[str, Any] = {}
    try:
        built["conveyor"] = resolve("conveyor", conveyor_config.backend)(conveyor_config)
        built["io"] = resolve("io", io_config.backend)(io_config)
        if servo:
            built["servo"] = resolve("servo", servo_config.backend)(servo_config, clock=clock)
        if cameras:
            calibration = config.camera_calibration()
            sizes = {name: getattr(calibration, name).image_size for name in ("model", "left", "right")}
            model_camera, stereo = make_cameras(config.cameras, sizes, source=urls.get("cameras"))
            if model_camera is None or stereo is None:
                raise ConfigError("cameras.devices: the cell needs the model camera and the left/right hand cameras")
            built["model_camera"], built["stereo"] = model_camera, stereo
    except BaseException as err:
        for device in built.values():  # whatever broke: no driver (nor its keep-alive) left open
            device.close()
        if isinstance(err, (ValueError, TypeError)) and not isinstance(err, KNOWN_ERRORS):
            raise ConfigError(f"cell devices: {err}") from err
        raise
    return CellDevices(clock=clock, **built)
