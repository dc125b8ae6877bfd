"""The exception tree of cellctl, built on the drivers' own tree.

Every error the controller raises on purpose derives from :class:`CellError`;
the device drivers stand alone and raise their own :class:`~drivers.errors.DriverError`
tree (drawn in :mod:`drivers.errors`, re-exported here so ``from cellctl.errors
import DriverTimeoutError`` keeps working)::

    CellError                       (cellctl)
    ├── ConfigError                 bad YAML, a wrong key, an impossible value
    ├── InputError                  a bad image, model file or CLI argument
    ├── MotionError                 kinematics, trajectory or workspace refusal
    │   └── SafetyRangeError        a target or path outside the safe volume
    ├── RecognitionError            the recognition worker died, hung or refused a request
    └── SupervisorError             a command refused by the state machine

    DriverError                     (drivers.errors: timeouts, links, faults, refusals, unconfirmed stops)

A place that must catch "anything that went wrong on purpose" catches
:data:`KNOWN_ERRORS`; a place that catches one kind catches its pair, so a
driver's error of that kind is caught as well:

    ==================  ==========================================================
    tuple               members
    ==================  ==========================================================
    KNOWN_ERRORS        CellError, DriverError
    CONFIG_ERRORS       ConfigError, DriverConfigError
    INPUT_ERRORS        InputError, InvalidArgumentError
    MOTION_ERRORS       MotionError, MotionAbortedError
    REFUSAL_ERRORS      SupervisorError, CommandRefusedError
    ==================  ==========================================================

Library exceptions (pymodbus, python-can, canopen, OpenCV, pydantic) are
translated at the boundary with ``raise ... from err`` so the cause stays in
the chain for the logs while the operator sees a specific message.  The CLI
maps both trees to its exit codes (:func:`cellctl.cli.common.exit_code`).
"""

from __future__ import annotations

from drivers.errors import (
    CommandRefusedError,
    DeviceFaultError,
    DriverConfigError,
    DriverError,
    DriverTimeoutError,
    InvalidArgumentError,
    MotionAbortedError,
    NotConnectedError,
    ProtocolError,
    SetpointRangeError,
    StopNotConfirmedError,
)

__all__ = [
    "CONFIG_ERRORS", "INPUT_ERRORS", "KNOWN_ERRORS", "MOTION_ERRORS", "REFUSAL_ERRORS",
    "CellError", "ConfigError", "InputError", "MotionError", "RecognitionError", "SafetyRangeError", "SupervisorError",
    "CommandRefusedError", "DeviceFaultError", "DriverConfigError", "DriverError", "DriverTimeoutError",
    "InvalidArgumentError", "MotionAbortedError", "NotConnectedError", "ProtocolError", "SetpointRangeError",
    "StopNotConfirmedError",
]


class CellError(Exception):
    """Root of every error cellctl raises on purpose."""

    exit_code = 1


class ConfigError(CellError):
    """A configuration file or value is wrong; the message names the key."""

    exit_code = 2


class InputError(CellError):
    """An input file or argument (image, model, pairs file) is unusable."""

    exit_code = 2


class MotionError(CellError):
    """A motion was refused or failed (IK, trajectory, following error)."""


class SafetyRangeError(MotionError):
    """A target or a path leaves the safe volume (the safe-range rule of the
    stereo-depth paper, ``002_…``); nothing moved."""


class RecognitionError(CellError):
    """The recognition worker process died, did not answer in time, or refused
    a request; the message says which (a new worker is starting)."""


class SupervisorError(CellError):
    """A supervisor command is not valid now; the message says why."""


KNOWN_ERRORS: tuple[type[Exception], ...] = (CellError, DriverError)
CONFIG_ERRORS: tuple[type[Exception], ...] = (ConfigError, DriverConfigError)
INPUT_ERRORS: tuple[type[Exception], ...] = (InputError, InvalidArgumentError)
MOTION_ERRORS: tuple[type[Exception], ...] = (MotionError, MotionAbortedError)
REFUSAL_ERRORS: tuple[type[Exception], ...] = (SupervisorError, CommandRefusedError)
