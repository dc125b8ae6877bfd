import pytest
import yaml

from cellctl.config.cell import load_cell_config
from cellctl.errors import ConfigError
from tests.conftest import REPO

SIM = REPO / "config" / "cell.sim.yaml"


def test_sim_cell_config_loads_with_its_files():
    config = load_cell_config(SIM)
    assert config.base_dir == SIM.parent
    assert len(config.arm_config().joints) == 7
    assert config.camera_calibration().model.belt_distance_mm > 0


def _write(tmp_path, data):
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(data))
    # The files the sim config names are relative to it.
    for name in ("cameras.yaml", "arm.yaml"):
        (tmp_path / name).write_text((REPO / "config" / name).read_text())
    return path


@pytest.mark.parametrize(
    "mutate, expected",
    [
        (lambda d: d["conveyor"].__setitem__("devce_id", 1), "conveyor.devce_id: unknown key; allowed keys here: "),
        (lambda d: d.__setitem__("conveyr", {}), "conveyr: unknown key; allowed keys here: arm, arm_file, cameras"),
        (lambda d: d["servo"].__setitem__("interface", "usb"), "servo.interface: Input should be 'virtual', 'slcan' or 'socketcan'"),
        (lambda d: d["sim"].__setitem__("speed", -1), "sim.speed: Input should be greater than 0"),
        (lambda d: d["cameras"].__setitem__("calibration", "missing.yaml"), "missing.yaml: file not found"),
        (lambda d: d["cameras"]["T_flange_hand"][2].__setitem__(3, 120.0), "cameras.T_flange_hand disagrees with the arm's tools.hand"),
    ],
)
def test_first_wrong_key_is_named(tmp_path, mutate, expected):
    data = yaml.safe_load(SIM.read_text())
    mutate(data)
    with pytest.raises(ConfigError) as info:
        load_cell_config(_write(tmp_path, data))
    assert expected in str(info.value)


def test_real_cell_example_is_a_valid_config_for_real_backends():
    example = REPO / "config" / "cell.example.yaml"
    config = load_cell_config(example)
    assert config.conveyor.backend == "modbus-rtu" and config.io.backend == "modbus-tcp"
    assert config.servo.backend == "canopen"
    assert {d.backend for d in config.cameras.devices.values()} == {"opencv"}
    assert config.sim is None or not config.sim  # nothing simulated
    # A held item stays held when the controller dies (the coupler's watchdog state).
    assert all(config.io.safe_state[f"valve_{pad}"] for pad in (1, 2, 3, 4))
    assert 0 < config.cycle.arm_speed_fraction < 1


@pytest.mark.parametrize("value", [0, 1.5, -0.1])
def test_arm_speed_fraction_out_of_range_is_named(tmp_path, value):
    data = yaml.safe_load(SIM.read_text())
    data["cycle"]["arm_speed_fraction"] = value
    with pytest.raises(ConfigError, match="cycle.arm_speed_fraction"):
        load_cell_config(_write(tmp_path, data))


def test_the_belt_direction_in_the_model_image_must_be_a_unit_vector():
    import pytest

    from cellctl.config.cell import CycleConfig
    from cellctl.config.loader import model_from_data
    from cellctl.errors import ConfigError

    assert model_from_data({"belt_direction_in_model_image": [1, 0]}, CycleConfig, source="cell.yaml") \
        .belt_direction_in_model_image == (1.0, 0.0)
    with pytest.raises(ConfigError, match=r"cell.yaml: belt_direction_in_model_image: .*must be a unit vector"):
        model_from_data({"belt_direction_in_model_image": [1, 1]}, CycleConfig, source="cell.yaml")
