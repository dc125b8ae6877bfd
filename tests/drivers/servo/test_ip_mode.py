"""Interpolated position mode (CiA 402 mode 7) on the virtual bus: per joint
in the config, beside CSP; the stream is the same for the caller."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.errors import DeviceFaultError
from drivers.servo import cia402 as c
from drivers.servo.cia402 import PowerState

from .conftest import close_rig, make_rig, ramp_source

MIXED = ["ip", "csp", "ip", "csp", "ip", "csp", "ip"]  # S1 S3 E2 W2 in IP


@pytest.fixture
def mixed_rig():
    rig = make_rig("virtual", operation_modes=MIXED)
    try:
        rig.link.connect()
        yield rig
    finally:
        close_rig(rig)


def _statusword(rig, name: str) -> int:
    return int.from_bytes(rig.link.read_object(name, c.STATUSWORD), "little")


def test_each_drive_is_configured_for_its_own_mode_and_rpdo_layout(mixed_rig):
    link = mixed_rig.link
    for name, mode in zip(link.joint_names, MIXED):
        expected = c.operation_mode(mode)
        assert int.from_bytes(link.read_object(name, c.MODES_OF_OPERATION_DISPLAY), "little") == expected
        mapped = int.from_bytes(link.read_object(name, c.RPDO1_MAPPING, 2), "little")
        assert mapped == c.rpdo1_mapping(expected)[1]
        assert link.states()[name].mode == expected


def test_enable_waits_for_ip_mode_active_on_the_ip_joints_only(mixed_rig):
    link = mixed_rig.link
    link.enable(timeout_s=5.0)
    for name, mode in zip(link.joint_names, MIXED):
        statusword = _statusword(mixed_rig, name)
        assert c.decode_state(statusword) == PowerState.OPERATION_ENABLED
        assert c.ip_mode_active(statusword) == (mode == "ip"), name  # bit 12: reserved (0) in CSP
    drive = mixed_rig.drive("S1")
    assert drive.ip_active and drive.last_controlword & c.CONTROLWORD_ENABLE_IP_MODE
    assert not mixed_rig.drive("S2").last_controlword & c.CONTROLWORD_ENABLE_IP_MODE


def test_a_mixed_config_streams_and_each_drive_takes_the_set_point_in_its_own_object(mixed_rig):
    link, rig = mixed_rig.link, mixed_rig
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    velocity = np.array([0.2, -0.2, 0.3, -0.3, 0.5, 0.5, -0.5])
    link.start_stream(ramp_source(start, velocity, 0.4))
    assert link.wait_stream(timeout_s=5.0)
    assert link.stream_error is None
    last = link.setpoints_rad()
    rig.wait_for(lambda: np.allclose(rig.plant.arm.positions_rad(), last, atol=1e-4), what="arm at the last set-point")
    assert np.all(np.sign(rig.plant.arm.positions_rad() - start) == np.sign(velocity))
    for j, (name, mode) in enumerate(zip(link.joint_names, MIXED)):
        drive = rig.drive(name)
        counts = drive.ip_record_counts if mode == "ip" else drive.rpdo_target_counts
        assert counts == round(last[j] * drive.counts_per_rad), name
    assert rig.plant.arm.following_error_faults == 0


def test_a_homed_ip_joint_goes_back_to_ip_mode_and_streams(mixed_rig):
    link = mixed_rig.link
    link.enable(timeout_s=5.0)
    link.home("S1", method=c.HOMING_ON_CURRENT_POSITION, offset_rad=0.1, timeout_s=10.0)
    assert link.states()["S1"].mode == c.MODE_IP and c.ip_mode_active(_statusword(mixed_rig, "S1"))
    start = link.positions_rad()
    link.start_stream(ramp_source(start, np.array([0.25, 0, 0, 0, 0, 0, 0]), 0.2))
    assert link.wait_stream(timeout_s=5.0) and link.stream_error is None
    target = link.setpoints_rad()[0]
    assert target - start[0] > 0.01  # it moved (how far depends on the last cycle before t = 0.2 s)
    mixed_rig.wait_for(lambda: abs(link.positions_rad()[0] - target) < 1e-4, what="S1 followed in IP after homing")



def test_a_drive_without_linear_interpolation_fails_connect_naming_the_joint(monkeypatch):
    from sim_backends.canopen import drives as sim_drives

    original = sim_drives.DriveSet._sdo_download

    def no_linear_interpolation(self, d, index, subindex, raw):  # a drive with manufacturer sub-modes only
        if index == c.INTERPOLATION_SUB_MODE_SELECT and d.node == 3:
            return c.sdo_abort(index, subindex, sim_drives.ABORT_RANGE)
        return original(self, d, index, subindex, raw)

    monkeypatch.setattr(sim_drives.DriveSet, "_sdo_download", no_linear_interpolation)
    rig = make_rig("virtual", operation_modes=MIXED)
    try:
        with pytest.raises(DeviceFaultError, match=r"joint S3 \(node 3\): SDO write 0x60C0:00 aborted: 0x06090030"):
            rig.link.connect()
    finally:
        close_rig(rig)
