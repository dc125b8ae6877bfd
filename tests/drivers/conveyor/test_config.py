"""The conveyor config: the shipped YAML, defaults = the documented map, one-line errors."""

from __future__ import annotations

from pathlib import Path

import pytest

from cellctl.config.loader import load_yaml, model_from_data
from cellctl.errors import ConfigError
from drivers.conveyor.config import ConveyorConfig
from drivers.registry import resolve

DEVICES = Path(__file__).resolve().parents[3] / "config" / "devices.sim.yaml"


def test_the_shipped_section_is_valid_and_equals_the_defaults():
    config = model_from_data(load_yaml(DEVICES)["conveyor"], ConveyorConfig, source="devices.sim.yaml: conveyor")
    assert config == ConveyorConfig()
    assert config.register_map.input_block() == (0, 5)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"url": "ftp://x"}, "devices.yaml: url: unsupported scheme 'ftp'"),
        ({"backend": "modbus-rtu", "url": "tcp://1.2.3.4:502"}, "backend modbus-rtu needs an rtu:// url"),
        ({"register_map": {"status_bits": {"fault": 16}}}, "register_map.status_bits.fault: Input should be less than or equal to 15"),
        ({"register_map": {"photo_eyes": {}}}, "at least one photo-eye is needed"),
        ({"speed": 3}, "devices.yaml: speed: unknown key"),
        ({"url": "rtu:///dev/ttyS0?baudrate=fast"}, "baudrate must be an integer (got 'fast')"),
    ],
)
def test_bad_values_are_one_line_errors_naming_the_key(data, message):
    with pytest.raises(ConfigError) as caught:
        model_from_data(data, ConveyorConfig, source="devices.yaml")
    assert message in str(caught.value)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize("backend", ["modbus-tcp", "modbus-rtu", "sim"])
def test_every_registered_backend_is_the_modbus_conveyor(backend):
    from drivers.conveyor.modbus import ModbusConveyor

    assert resolve("conveyor", backend) is ModbusConveyor


def test_the_keepalive_must_fit_three_times_into_the_comm_timeout():
    with pytest.raises(ConfigError) as caught:
        model_from_data({"comm_timeout_s": 0.5, "keepalive_period_s": 0.2}, ConveyorConfig, source="devices.yaml")
    message = str(caught.value)
    assert message.startswith("devices.yaml: (top level): keepalive_period_s (0.2) must be at most a third of comm_timeout_s (0.5)")
    assert "\n" not in message
    # null switches the watchdog off: any keep-alive period is then fine
    assert model_from_data({"comm_timeout_s": None, "keepalive_period_s": 5.0}, ConveyorConfig, source="x").comm_timeout_s is None
    assert ConveyorConfig().comm_timeout_s == 0.5


@pytest.mark.parametrize(("value", "message"), [(0.001, "greater than or equal to 0.01"), (1000, "less than or equal to 655.35")])
def test_comm_timeout_outside_the_register_range_is_refused(value, message):
    with pytest.raises(ConfigError, match=f"devices.yaml: comm_timeout_s: Input should be {message}"):
        model_from_data({"comm_timeout_s": value}, ConveyorConfig, source="devices.yaml")
