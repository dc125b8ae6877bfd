"""The devices the daemon drives: conveyor, I/O coupler and servo link, built
from the cell configuration through the backend registry.

:func:`connect_devices` opens every link and proves it with one request
(conveyor status, I/O inputs, servo first feedback) before it returns, so the
daemon's ``READY=1`` means "every driver is connected".  A device that fails
closes the ones already open and raises its DriverError (the daemon exits
non-zero; systemd restarts it).

:class:`CellDeviceSet` is the control API's view of the drivers: stops
(quick stop of the drives, conveyor stop, outputs to their safe state), the
interlock inputs, reading and forcing outputs.  With the whole cell the
drivers belong to the cell controller (``owned=False``: closing the set
leaves them open for it to close).

The safe state keeps a held item held: the valves of pads whose vacuum switch
reports an item, and the compressor that feeds them, stay on (dropping an
item is not safe; the same rule as the E-stop's).
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

from cellctl.errors import ConfigError
from cellctl.logs import get_logger

log = get_logger("daemon.devices")


class CellDeviceSet:
    """:class:`~cellctl.daemon.controller.CellDevices` on the real drivers."""

    def __init__(self, conveyor: Any, io: Any, servo: Any | None, *, owned: bool = True) -> None:
        self.conveyor = conveyor
        self.io = io
        self.servo = servo
        self.owned = owned

    @property
    def names(self) -> list[str]:
        return ["conveyor", "io"] + (["servo"] if self.servo is not None else [])

    def quick_stop(self) -> None:
        if self.servo is not None:
            self.servo.quick_stop()

    def stop_conveyor(self) -> None:
        self.conveyor.stop()

    def outputs_safe(self) -> None:
        try:
            vacuum = self.io.read_inputs().vacuum
        except Exception as err:  # cannot tell: keep the valves as they are
            log.error("vacuum switches unreadable; valves left as they are", error=str(err))
            vacuum = (True,) * 4
        keep = [f"valve_{pad}" for pad, on in enumerate(vacuum, start=1) if on]
        if keep:
            keep.append("compressor")
            log.warning("safe state keeps a held item held", outputs=keep)
        self.io.safe_state(keep=keep)

    def set_output(self, name: str, on: bool) -> None:
        self.io.set_output(name, on)

    def read_io(self) -> dict[str, Any]:
        inputs = self.io.read_inputs()
        data = asdict(inputs)
        data["vacuum"] = list(data["vacuum"])
        data["signals"] = dict(inputs.signals)
        return {"outputs": self.io.read_outputs(), "inputs": data}

    def read_interlock_inputs(self):
        from cellctl.supervisor.interlocks import IoSnapshot

        return IoSnapshot.from_inputs(self.io.read_inputs())

    def close(self) -> None:
        if not self.owned:
            return
        for device in (self.servo, self.io, self.conveyor):
            if device is None:
                continue
            try:
                device.close()
            except Exception as err:  # close the others anyway
                log.error("device close failed", device=type(device).__name__, error=str(err))


def connect_devices(config: Any, *, with_servo: bool = True) -> CellDeviceSet:
    """Build and connect the devices of ``config`` (a :class:`CellConfig`)."""
    from drivers.registry import resolve

    if config is None:
        raise ConfigError("the daemon needs --config FILE to drive devices (or --dry-run for none)")
    opened: list[Any] = []
    try:
        conveyor = resolve("conveyor", config.conveyor.backend)(config.conveyor)
        opened.append(conveyor)
        conveyor.status()  # proves the link (NotConnectedError/DriverTimeoutError otherwise)
        io = resolve("io", config.io.backend)(config.io)
        opened.append(io)
        io.read_inputs()
        servo = None
        if with_servo:
            if config.servo.channel == "auto":
                raise ConfigError("servo.channel: 'auto' is resolved by `cellctl sim serve` only; "
                                  "give the adapter (e.g. /dev/cellctl-slcan or can0)")
            servo = resolve("servo", config.servo.backend)(config.servo)
            opened.append(servo)
            servo.connect()
    except BaseException:
        for device in reversed(opened):
            try:
                device.close()
            except Exception:
                pass
        raise
    devices = CellDeviceSet(conveyor, io, servo)
    log.info("devices connected", devices=devices.names)
    return devices
