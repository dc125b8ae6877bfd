"""The CiA 402 codec: state machine, PDO payloads, SDO frames, units."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, strategies as st

from cellctl.config.loader import model_from_data
from cellctl.errors import ConfigError
from drivers.errors import DriverConfigError
from drivers.servo import cia402 as c
from drivers.servo.cia402 import PowerState
from drivers.servo.config import ServoConfig
from drivers.servo.dictionary import OBJECTS, build_object_dictionary, decode_value, encode_value


@pytest.mark.parametrize("state", list(PowerState))
def test_every_state_decodes_from_its_own_statusword_bits(state):
    for extra in (0, c.STATUS_REMOTE | c.STATUS_TARGET_REACHED, c.STATUS_STO_ACTIVE | c.STATUS_POSITION_VALID):
        assert c.decode_state(c.encode_state(state) | extra) == state


def test_the_master_walks_a_drive_to_operation_enabled_through_the_cia402_path():
    state, path = PowerState.SWITCH_ON_DISABLED, []
    for _ in range(5):
        controlword = c.step_toward(state, PowerState.OPERATION_ENABLED)
        state = c.apply_command(state, c.command_of(controlword))
        path.append(state)
        if state == PowerState.OPERATION_ENABLED:
            break
    assert path == [PowerState.READY_TO_SWITCH_ON, PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED]


def test_quick_stop_then_disable_voltage_leaves_quick_stop_active():
    state = c.apply_command(PowerState.OPERATION_ENABLED, "quick_stop")
    assert state == PowerState.QUICK_STOP_ACTIVE
    assert c.apply_command(state, "enable_operation") == PowerState.QUICK_STOP_ACTIVE
    assert c.apply_command(state, c.command_of(c.step_toward(state, PowerState.OPERATION_ENABLED))) == \
        PowerState.SWITCH_ON_DISABLED


def test_fault_is_left_only_by_the_drive_on_a_fault_reset_edge():
    for command in ("shutdown", "switch_on", "enable_operation", "disable_voltage", "quick_stop"):
        assert c.apply_command(PowerState.FAULT, command) == PowerState.FAULT
    assert c.step_toward(PowerState.FAULT, PowerState.OPERATION_ENABLED) == c.CONTROLWORD_DISABLE_VOLTAGE


def test_homing_start_bit_does_not_change_the_command():
    assert c.command_of(c.CONTROLWORD_ENABLE_OPERATION | c.CONTROLWORD_HOMING_START) == "enable_operation"


@given(st.integers(0, 0xFFFF), st.integers(-(2**31), 2**31 - 1), st.sampled_from([1, 6, 8]))
def test_rpdo1_round_trip(controlword, target, mode):
    payload = c.pack_rpdo1(controlword, target, mode)
    assert len(payload) == 7
    assert c.unpack_rpdo1(payload) == (controlword, target, mode)


@given(st.integers(0, 0xFFFF), st.integers(-(2**31), 2**31 - 1), st.integers(-(2**31), 2**31 - 1),
       st.integers(0, 0xFFFF), st.booleans())
def test_tpdo_round_trips(statusword, position, velocity, code, brake):
    one, two = bytearray(7), bytearray(7)
    c.pack_tpdo1_into(one, statusword, position, 8)
    c.pack_tpdo2_into(two, velocity, code, brake)
    assert c.unpack_tpdo1(bytes(one)) == (statusword, position, 8)
    assert c.unpack_tpdo2(bytes(two)) == (velocity, code, brake)


def test_short_pdo_payloads_are_refused():
    with pytest.raises(ValueError, match="TPDO1 needs 7 bytes, got 3"):
        c.unpack_tpdo1(b"\x00\x01\x02")


@given(st.integers(0, 0xFFFF), st.integers(0, 255), st.binary(min_size=1, max_size=4))
def test_sdo_expedited_upload_round_trip(index, subindex, value):
    frame = c.sdo_expedited_upload_response(index, subindex, value)
    assert len(frame) == 8
    assert c.parse_sdo_upload_response(frame, index, subindex) == value


def test_sdo_reply_for_another_object_is_refused():
    frame = c.sdo_expedited_upload_response(0x6064, 0, b"\x01\x02\x03\x04")
    with pytest.raises(ValueError, match="expected 0x6041:00"):
        c.parse_sdo_upload_response(frame, 0x6041, 0)


@given(st.floats(-4.5, 4.5, allow_nan=False))
def test_units_round_trip_to_one_count(rad):
    scale = c.JointScale(8192, 160.0)
    assert abs(scale.counts_to_rad(scale.rad_to_counts(rad)) - rad) <= 0.5 / scale.counts_per_rad + 1e-15


def test_one_joint_revolution_is_counts_per_rev_times_gear_ratio():
    assert c.JointScale(8192, 80.0).rad_to_counts(2 * math.pi) == 8192 * 80


def test_dictionary_values_encode_by_their_cia301_type():
    assert decode_value(0x6041, 0, encode_value(0x6041, 0, 0x1237)) == 0x1237
    with pytest.raises(ValueError, match="needs 2 bytes"):
        decode_value(0x6041, 0, b"\x00")
    od = build_object_dictionary()
    assert od[0x6041].name == "statusword"
    assert od[0x1A00][1].default == c.mapping_entry(0x6041, 0, 16)
    assert all(entry.size in (1, 2, 4) for entry in OBJECTS.values())


def test_config_errors_name_the_key():
    with pytest.raises(ConfigError, match="joints: the PA-10 has 7 joints, got 1"):
        model_from_data({"joints": [ServoConfig().joints[0].model_dump()]}, ServoConfig, source="servo.yaml")
    with pytest.raises(ConfigError, match=r"interface: Input should be 'virtual', 'slcan' or 'socketcan'"):
        model_from_data({"interface": "usb"}, ServoConfig, source="servo.yaml")
    with pytest.raises(ConfigError, match="heartbeat_timeout_s must exceed"):
        model_from_data({"heartbeat_timeout_s": 0.05}, ServoConfig, source="servo.yaml")
    with pytest.raises(DriverConfigError, match="expected virtual://NAME"):
        ServoConfig.from_url("can0")


def test_shipped_sim_config_loads():
    from pathlib import Path

    from cellctl.config.loader import load_yaml

    path = Path(__file__).resolve().parents[3] / "config" / "servo.sim.yaml"
    config = model_from_data(load_yaml(path)["servo"], ServoConfig, source=str(path))
    assert [j.node for j in config.joints] == [1, 2, 3, 4, 5, 6, 7]
    assert config.period_s == 0.004


def test_an_unknown_operation_mode_is_a_one_line_config_error():
    joints = [joint.model_dump() for joint in ServoConfig().joints]
    joints[3]["operation_mode"] = "pp"
    with pytest.raises(ConfigError) as caught:
        model_from_data({"joints": joints}, ServoConfig, source="servo.yaml")
    message = str(caught.value)
    assert "\n" not in message
    assert "servo.yaml: joints[3].operation_mode: Input should be 'csp' or 'ip' (got 'pp')" in message


def test_ip_mode_maps_the_set_point_to_the_data_record_in_the_same_place_of_rpdo1():
    csp, ip = c.rpdo1_mapping(c.MODE_CSP), c.rpdo1_mapping(c.MODE_IP)
    assert csp[0] == ip[0] and csp[2] == ip[2]  # controlword, modes of operation
    assert ip[1] == c.mapping_entry(c.INTERPOLATION_DATA_RECORD, 1, 32) and csp[1] == c.mapping_entry(0x607A, 0, 32)
    assert [bits for *_, bits in c.RPDO1_LAYOUT_IP] == [bits for *_, bits in c.RPDO1_LAYOUT]
    assert OBJECTS[(c.INTERPOLATION_DATA_RECORD, 1)].data_type == "i32"
    assert OBJECTS[(c.INTERPOLATION_SUB_MODE_SELECT, 0)].data_type == "i16"


@pytest.mark.parametrize("controlword", [c.CONTROLWORD_SHUTDOWN, c.CONTROLWORD_SWITCH_ON, c.CONTROLWORD_QUICK_STOP,
                                         c.CONTROLWORD_DISABLE_VOLTAGE, c.CONTROLWORD_FAULT_RESET])
def test_enable_ip_mode_bit_only_rides_on_enable_operation(controlword):
    assert c.operation_controlword(controlword, c.MODE_IP) == controlword
    enabled = c.operation_controlword(c.CONTROLWORD_ENABLE_OPERATION, c.MODE_IP)
    assert c.command_of(enabled) == "enable_operation" and enabled & c.CONTROLWORD_ENABLE_IP_MODE
