"""The link part of every Modbus device section (conveyor, I/O coupler).

>>> from drivers.validation import validate_config
>>> validate_config({"backend": "modbus-rtu", "url": "tcp://127.0.0.1:502"}, ModbusLinkConfig, source="devices.yaml")
Traceback (most recent call last):
...
drivers.errors.DriverConfigError: devices.yaml: (top level): backend modbus-rtu needs an rtu:// url, got 'tcp://127.0.0.1:502'
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.errors import DriverConfigError
from drivers.modbus_transport import parse_url


class ModbusLinkConfig(BaseModel):
    """Backend, URL and timing of one Modbus device; subclasses add the map."""

    model_config = ConfigDict(extra="forbid")
    backend: Literal["modbus-tcp", "modbus-rtu", "sim"] = "sim"
    url: str = "tcp://127.0.0.1:502"
    device_id: int = Field(1, ge=0, le=247)
    timeout_s: float = Field(0.5, gt=0, le=30)
    retries: int = Field(1, ge=0, le=10)
    poll_period_s: float = Field(0.01, gt=0, le=1)

    @field_validator("url")
    @classmethod
    def _url(cls, value: str) -> str:
        try:
            parse_url(value, key="url")
        except DriverConfigError as err:  # re-raised as ValueError so the loader names the file and key
            raise ValueError(str(err).removeprefix("url: ")) from None
        return value

    @model_validator(mode="after")
    def _scheme_matches_backend(self) -> "ModbusLinkConfig":
        scheme = parse_url(self.url).scheme
        if self.backend == "modbus-tcp" and scheme != "tcp":
            raise ValueError(f"backend modbus-tcp needs a tcp:// url, got {self.url!r}")
        if self.backend == "modbus-rtu" and scheme != "rtu":
            raise ValueError(f"backend modbus-rtu needs an rtu:// url, got {self.url!r}")
        return self
