"""The one exception tree of the drivers.

Like python-can's ``CanError`` and pymodbus's ``ModbusException``, every
error a driver raises on purpose derives from :class:`DriverError`, and the
drivers import nothing from the application above them::

    DriverError                     anything a device driver reports
    ├── DriverConfigError           a driver setting, URL or backend name is wrong
    ├── NotConnectedError           no link to the device (closed, unplugged, refused)
    ├── DriverTimeoutError          the device did not answer within timeout_s
    ├── ProtocolError               bytes on the wire that do not parse
    ├── DeviceFaultError            the device answered with a fault or exception code
    │   └── FrameFaultError         a black or frozen camera frame (drivers.camera.frames)
    ├── InvalidArgumentError        an argument the device cannot take; nothing was sent
    ├── CommandRefusedError         a command not valid in the device's present state
    ├── MotionAbortedError          a motion the driver ran ended early (a stop, a bad setpoint)
    │   └── SetpointRangeError      a setpoint outside the configured joint range
    └── StopNotConfirmedError       a stop the drives did not confirm within its deadline

Library exceptions (pymodbus, python-can, canopen, pyserial, OpenCV) are
translated at the boundary with ``raise ... from err``: the cause stays in the
chain for the logs, the caller sees one of the classes above.

>>> err = StopNotConfirmedError(["S2", "E1"], 0.25, device="servo")
>>> str(err), err.devices
('servo: stop not confirmed on S2, E1 within 0.25 s', ('S2', 'E1'))
>>> isinstance(err, DriverError), isinstance(SetpointRangeError("x"), MotionAbortedError)
(True, True)
"""

from __future__ import annotations

from collections.abc import Iterable


class DriverError(Exception):
    """Root of every error a driver raises on purpose; ``device`` names the device when known."""

    def __init__(self, message: str, *, device: str | None = None) -> None:
        self.device = device
        super().__init__(f"{device}: {message}" if device else message)


class DriverConfigError(DriverError):
    """A driver's configuration is wrong (bad URL, unknown backend, missing
    optional library); the message names the key or the package to install."""


class NotConnectedError(DriverError):
    """The link to the device is down (never opened, closed, or lost)."""


class DriverTimeoutError(DriverError):
    """The device did not answer within its timeout."""


class ProtocolError(DriverError):
    """Bytes from the device do not parse as the protocol says."""


class DeviceFaultError(DriverError):
    """The device reported a fault (Modbus exception, CiA 402 fault, ...)."""


class InvalidArgumentError(DriverError):
    """An argument the device cannot take (unknown output, speed outside its
    range, a bad timeout); refused before anything was sent."""


class CommandRefusedError(DriverError):
    """A command that is not valid in the device's present state (a stream
    while a joint is disabled, homing while a stream runs); nothing was sent."""


class MotionAbortedError(DriverError):
    """A motion the driver ran ended before its end: interrupted by a stop, or
    stopped because its setpoint source failed or gave an impossible setpoint."""


class SetpointRangeError(MotionAbortedError):
    """A setpoint outside the configured range of a joint; it was not sent."""


class StopNotConfirmedError(DriverError):
    """A stop was requested but the devices in ``devices`` did not confirm it
    from their own feedback within ``deadline_s``: the caller must act (the
    safety output, the next layer of stopping), never take it as stopped."""

    def __init__(self, devices: Iterable[str], deadline_s: float, *, device: str | None = None) -> None:
        self.devices = tuple(devices)
        self.deadline_s = deadline_s
        super().__init__(f"stop not confirmed on {', '.join(self.devices)} within {deadline_s:g} s", device=device)
