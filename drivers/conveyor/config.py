"""Configuration of the conveyor drive: link, timing and the register map.

Defaults are the map of ``docs/protocols.md`` ("Conveyor (Modbus)"); every
address and bit can be changed to fit a real VFD or PLC.

>>> ConveyorConfig().register_map.photo_eyes["pick_station"]
2
>>> from drivers.validation import validate_config
>>> validate_config({"timeout_s": -1}, ConveyorConfig, source="devices.yaml")
Traceback (most recent call last):
...
drivers.errors.DriverConfigError: devices.yaml: timeout_s: Input should be greater than 0 (got -1)
>>> validate_config({"comm_timeout_s": 0.2, "keepalive_period_s": 0.1}, ConveyorConfig, source="devices.yaml")
Traceback (most recent call last):
...
drivers.errors.DriverConfigError: devices.yaml: (top level): keepalive_period_s (0.1) must be at most a third of comm_timeout_s (0.2), or the drive's communication watchdog stops the belt between keep-alives
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from drivers.modbus_config import ModbusLinkConfig


class ControlBits(BaseModel):
    """Bits of the control word (holding register ``control_word``)."""

    model_config = ConfigDict(extra="forbid")
    run: int = Field(0, ge=0, le=15)
    reverse: int = Field(1, ge=0, le=15)
    fault_reset: int = Field(7, ge=0, le=15)


class StatusBits(BaseModel):
    """Bits of the status word (input register ``status_word``)."""

    model_config = ConfigDict(extra="forbid")
    running: int = Field(0, ge=0, le=15)
    at_speed: int = Field(1, ge=0, le=15)
    fault: int = Field(3, ge=0, le=15)
    remote_enabled: int = Field(7, ge=0, le=15)


class ConveyorRegisterMap(BaseModel):
    """0-based Modbus addresses of the drive."""

    model_config = ConfigDict(extra="forbid")
    # holding registers
    control_word: int = Field(0, ge=0, le=65535)
    speed_setpoint: int = Field(1, ge=0, le=65535)  # mm/s
    acceleration: int = Field(2, ge=0, le=65535)  # mm/s²
    comm_timeout: int = Field(3, ge=0, le=65535)  # 10 ms per count, 0 = off (communication-loss watchdog)
    # Stop on a photo-eye's rising edge, done by the drive itself (a VFD's "stop
    # on digital input"): 0 = off, n = the eye at discrete input n - 1; the drive
    # clears it when it stops.  null = the drive has no such function.
    stop_at_eye: int | None = Field(4, ge=0, le=65535)
    # input registers: status, actual speed, position (2 words), fault code
    status_word: int = Field(0, ge=0, le=65535)
    actual_speed: int = Field(1, ge=0, le=65535)  # mm/s, signed int16 (reverse < 0)
    position: int = Field(2, ge=0, le=65534)  # uint32 over 2 registers
    fault_code: int = Field(4, ge=0, le=65535)
    # Rising edges of each photo-eye, counted by the drive (uint16, wraps): the
    # eye at discrete input a is counted at input register edge_counts + a.  An
    # edge between two polls is still seen.  null = the drive has no counters.
    edge_counts: int | None = Field(5, ge=0, le=65535)
    position_high_word_first: bool = True
    position_mm_per_count: float = Field(0.1, gt=0)
    # discrete inputs
    photo_eyes: dict[str, int] = Field(
        default_factory=lambda: {"entry": 0, "model_station": 1, "pick_station": 2, "belt_end": 3}
    )
    control_bits: ControlBits = Field(default_factory=ControlBits)
    status_bits: StatusBits = Field(default_factory=StatusBits)

    @field_validator("photo_eyes")
    @classmethod
    def _eyes(cls, value: dict[str, int]) -> dict[str, int]:
        if not value:
            raise ValueError("at least one photo-eye is needed")
        for name, address in value.items():
            if not 0 <= address <= 65535:
                raise ValueError(f"photo-eye {name!r}: address {address} outside 0..65535")
        return value

    @model_validator(mode="after")
    def _counters_fit(self) -> "ConveyorRegisterMap":
        if self.edge_counts is not None and self.edge_counts + max(self.photo_eyes.values()) > 65535:
            raise ValueError(f"edge_counts {self.edge_counts} + photo-eye address {max(self.photo_eyes.values())} "
                             "is beyond input register 65535")
        if self.stop_at_eye is not None and self.stop_at_eye in (self.control_word, self.speed_setpoint,
                                                                 self.acceleration, self.comm_timeout):
            raise ValueError(f"stop_at_eye {self.stop_at_eye} is the address of another holding register")
        return self

    def edge_count_block(self) -> tuple[int, int] | None:
        """(first address, count) of one read covering every photo-eye's edge counter; None without counters."""
        if self.edge_counts is None:
            return None
        addresses = self.photo_eyes.values()
        return self.edge_counts + min(addresses), max(addresses) - min(addresses) + 1

    def input_block(self) -> tuple[int, int]:
        """(first address, count) of one read covering every input register."""
        addresses = [self.status_word, self.actual_speed, self.position, self.position + 1, self.fault_code]
        return min(addresses), max(addresses) - min(addresses) + 1


class ConveyorConfig(ModbusLinkConfig):
    """The ``conveyor:`` section of the device config (link fields in ModbusLinkConfig)."""

    url: str = "tcp://127.0.0.1:5020"
    max_speed_mm_s: float = Field(500.0, gt=0, le=65535)
    acceleration_mm_s2: float = Field(1000.0, gt=0, le=65535)
    # The drive's communication-loss watchdog (holding register comm_timeout,
    # written on every new link and before every run command): with no
    # answered request for comm_timeout_s while the belt runs, the drive ramps
    # it to a stop and latches fault 0x7520.  null = leave the drive's watchdog off.
    comm_timeout_s: float | None = Field(0.5, ge=0.01, le=655.35)
    # While the belt runs, a status read whenever the link has been quiet this long.
    keepalive_period_s: float = Field(0.05, gt=0, le=30)
    register_map: ConveyorRegisterMap = Field(default_factory=ConveyorRegisterMap)

    @model_validator(mode="after")
    def _keepalive_within_comm_timeout(self) -> "ConveyorConfig":
        # Three keep-alives per watchdog period: one lost or late answer does not stop the belt.
        if self.comm_timeout_s is not None and 3 * self.keepalive_period_s > self.comm_timeout_s + 1e-9:
            raise ValueError(
                f"keepalive_period_s ({self.keepalive_period_s}) must be at most a third of comm_timeout_s "
                f"({self.comm_timeout_s}), or the drive's communication watchdog stops the belt between keep-alives"
            )
        return self

