"""Configuration of the digital I/O coupler: link, keep-alive, watchdog, signal map.

Defaults are the map of ``docs/protocols.md`` ("I/O coupler (Modbus)").

>>> IOConfig().outputs["compressor"], IOConfig().inputs["estop_healthy"]
(4, 5)
>>> from drivers.validation import validate_config
>>> validate_config({"keepalive_period_s": 1.0, "watchdog_s": 0.5}, IOConfig, source="devices.yaml")
Traceback (most recent call last):
...
drivers.errors.DriverConfigError: devices.yaml: (top level): keepalive_period_s (1.0) must be shorter than watchdog_s (0.5), or the coupler drops its outputs between keep-alives
"""

from __future__ import annotations

from pydantic import Field, field_validator, model_validator

from drivers.modbus_config import ModbusLinkConfig

PAD_COUNT = 4

DEFAULT_OUTPUTS = {
    "valve_1": 0, "valve_2": 1, "valve_3": 2, "valve_4": 3,
    "compressor": 4, "blow_off": 5,
    "light_green": 6, "light_amber": 7, "light_red": 8, "buzzer": 9,
}
DEFAULT_INPUTS = {
    "vacuum_1": 0, "vacuum_2": 1, "vacuum_3": 2, "vacuum_4": 3,
    "air_pressure_ok": 4, "estop_healthy": 5, "door_closed": 6,
    "start_button": 7, "reset_button": 8,
}


class IOConfig(ModbusLinkConfig):
    """The ``io:`` section of the device config (coils = outputs, discrete inputs = inputs;
    link fields in ModbusLinkConfig)."""

    url: str = "tcp://127.0.0.1:5021"
    timeout_s: float = Field(0.3, gt=0, le=30)
    # The coupler's own watchdog (set in the coupler; the simulated one reads it
    # from here) and the period at which the driver's keep-alive talks to it.
    watchdog_s: float = Field(0.5, gt=0, le=60)
    keepalive_period_s: float = Field(0.1, gt=0, le=30)
    outputs: dict[str, int] = Field(default_factory=lambda: dict(DEFAULT_OUTPUTS))
    inputs: dict[str, int] = Field(default_factory=lambda: dict(DEFAULT_INPUTS))
    # Value of every output in the safe state (driver.safe_state() and the watchdog).
    safe_state: dict[str, bool] = Field(default_factory=dict)

    @field_validator("outputs", "inputs")
    @classmethod
    def _addresses(cls, value: dict[str, int]) -> dict[str, int]:
        seen: dict[int, str] = {}
        for name, address in value.items():
            if not 0 <= address <= 65535:
                raise ValueError(f"{name}: address {address} outside 0..65535")
            if address in seen:
                raise ValueError(f"{name} and {seen[address]} share address {address}")
            seen[address] = name
        return value

    @model_validator(mode="after")
    def _consistent(self) -> "IOConfig":
        if self.keepalive_period_s >= self.watchdog_s:
            raise ValueError(
                f"keepalive_period_s ({self.keepalive_period_s}) must be shorter than watchdog_s "
                f"({self.watchdog_s}), or the coupler drops its outputs between keep-alives"
            )
        for pad in range(1, PAD_COUNT + 1):
            if f"valve_{pad}" not in self.outputs:
                raise ValueError(f"outputs: valve_{pad} is missing (one valve per suction pad)")
            if f"vacuum_{pad}" not in self.inputs:
                raise ValueError(f"inputs: vacuum_{pad} is missing (one vacuum switch per suction pad)")
        unknown = set(self.safe_state) - set(self.outputs)
        if unknown:
            raise ValueError(f"safe_state: unknown output(s) {', '.join(sorted(unknown))}")
        return self

    def safe_value(self, name: str) -> bool:
        """Safe state of output ``name`` (False unless configured)."""
        return bool(self.safe_state.get(name, False))
