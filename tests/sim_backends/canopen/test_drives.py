"""The simulated drives on the raw virtual bus: NMT, SDO server, PDOs, SYNC."""

from __future__ import annotations

import struct
import time
import uuid

import can
import pytest
from hypothesis import given, strategies as st

from drivers.servo import cia402 as c
from drivers.servo.config import ServoConfig
from sim_backends.canopen import start_servo_nodes
from sim_backends.canopen.slcan import LineSplitter, encode_frame, parse_frame
from sim_backends.plant import Plant


@pytest.fixture
def bus_and_drives():
    config = ServoConfig(channel=f"raw-{uuid.uuid4().hex[:8]}")
    plant = Plant()
    plant.start()
    service = start_servo_nodes(plant, config)
    bus = can.Bus(interface="virtual", channel=config.channel)
    try:
        yield bus, service
    finally:
        bus.shutdown()
        service.close()
        plant.stop()


def _expect(bus, cob_id: int, timeout_s: float = 1.0) -> bytes:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        msg = bus.recv(0.05)
        if msg is not None and msg.arbitration_id == cob_id:
            return bytes(msg.data)
    raise AssertionError(f"no frame 0x{cob_id:03X} within {timeout_s} s")


def _sdo(bus, node: int, request: bytes) -> bytes:
    bus.send(can.Message(arbitration_id=0x600 + node, data=request, is_extended_id=False))
    return _expect(bus, 0x580 + node)


def _download(bus, node, index, subindex, fmt, value) -> bytes:
    return _sdo(bus, node, c.sdo_expedited_download_request(index, subindex, struct.pack(fmt, value)))


def test_nmt_start_enables_tpdos_on_sync_and_pre_operational_stops_them(bus_and_drives):
    bus, service = bus_and_drives
    bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
    time.sleep(0.05)
    assert bus.recv(0.05) is None  # pre-operational: no PDOs
    bus.send(can.Message(arbitration_id=0x000, data=bytes([c.NMT_START, 0]), is_extended_id=False))
    time.sleep(0.02)
    bus.send(can.Message(arbitration_id=0x080, data=b"", is_extended_id=False))
    statusword, position, mode = c.unpack_tpdo1(_expect(bus, 0x185))
    assert c.decode_state(statusword) == c.PowerState.SWITCH_ON_DISABLED and mode == c.MODE_CSP
    assert all(d.nmt == "op" for d in service.drives.drives)


def test_heartbeat_producer_time_written_by_sdo_starts_heartbeats(bus_and_drives):
    bus, service = bus_and_drives
    assert _download(bus, 4, c.PRODUCER_HEARTBEAT_TIME, 0, "<H", 20)[0] == 0x60
    assert _expect(bus, 0x704) == bytes([c.HEARTBEAT_PRE_OPERATIONAL])


def test_sdo_server_refuses_wrong_writes_with_cia301_abort_codes(bus_and_drives):
    bus, _ = bus_and_drives
    abort = lambda reply: (reply[0], struct.unpack_from("<I", reply, 4)[0])
    assert abort(_download(bus, 1, c.STATUSWORD, 0, "<H", 0)) == (0x80, 0x06010002)  # read only
    assert abort(_download(bus, 1, c.PRODUCER_HEARTBEAT_TIME, 0, "<I", 5)) == (0x80, 0x06070010)  # length
    assert abort(_download(bus, 1, c.TPDO1_MAPPING, 1, "<I", c.mapping_entry(0x6077, 0, 16))) == (0x80, 0x06040042)
    assert abort(_download(bus, 1, c.MODES_OF_OPERATION, 0, "<b", 3)) == (0x80, 0x06090030)


def test_csp_target_takes_effect_at_sync_not_at_the_rpdo(bus_and_drives):
    bus, service = bus_and_drives
    send = lambda cob, data: bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
    send(0x000, bytes([c.NMT_START, 1]))
    for controlword in (c.CONTROLWORD_SHUTDOWN, c.CONTROLWORD_SWITCH_ON, c.CONTROLWORD_ENABLE_OPERATION):
        send(0x201, c.pack_rpdo1(controlword, 0, c.MODE_CSP))
        time.sleep(0.01)
    drive = service.drives.by_node[1]
    assert drive.power_state == c.PowerState.OPERATION_ENABLED
    counts = 2000
    send(0x201, c.pack_rpdo1(c.CONTROLWORD_ENABLE_OPERATION, counts, c.MODE_CSP))
    time.sleep(0.02)
    arm = service.plant.arm
    assert arm.target_rad[0] == pytest.approx(0.0)  # not yet: waits for SYNC
    send(0x080, b"")
    time.sleep(0.02)
    assert arm.target_rad[0] == pytest.approx(counts / drive.counts_per_rad)


@given(st.integers(0, 0x7FF), st.binary(max_size=8))
def test_slcan_frames_round_trip(cob_id, data):
    line = encode_frame(cob_id, data)
    assert line.endswith(b"\r")
    assert parse_frame(line[:-1].decode()) == (cob_id, data)


@given(st.lists(st.sampled_from([b"O", b"t0800", b"t18170102030405060708"[:12]]), max_size=5), st.integers(1, 7))
def test_line_splitter_keeps_lines_whatever_the_chunking(lines, chunk):
    stream = b"".join(line + b"\r" for line in lines)
    splitter = LineSplitter()
    got = []
    for i in range(0, len(stream), chunk):
        got += splitter.feed(stream[i : i + chunk])
    assert got == [line.decode() for line in lines]


@given(st.binary(max_size=200))
def test_the_simulated_adapter_survives_any_bytes(data):
    from sim_backends.canopen.ports import SlcanPtyPort

    port = SlcanPtyPort()
    try:
        port.is_open = True
        for line in LineSplitter().feed(data + b"\r"):
            port._line(line)  # never raises: a bad line is counted and answered with BEL
        frames = list(port._frames)
        assert all(0 <= cob <= 0x7FF and len(payload) <= 8 for cob, payload in frames)
    finally:
        port.close()


def _enable_node_1(bus, mode: int) -> None:
    send = lambda cob, data: bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
    send(0x000, bytes([c.NMT_START, 1]))
    for controlword in (c.CONTROLWORD_SHUTDOWN, c.CONTROLWORD_SWITCH_ON, c.CONTROLWORD_ENABLE_OPERATION):
        send(0x201, c.pack_rpdo1(controlword, 0, mode))
        time.sleep(0.01)


def test_ip_sub_modes_other_than_linear_interpolation_are_refused_with_an_sdo_abort(bus_and_drives):
    bus, _ = bus_and_drives
    abort = lambda reply: (reply[0], struct.unpack_from("<I", reply, 4)[0])
    for sub_mode in (1, -1):
        assert abort(_download(bus, 1, c.INTERPOLATION_SUB_MODE_SELECT, 0, "<h", sub_mode)) == (0x80, 0x06090030)
    assert _download(bus, 1, c.INTERPOLATION_SUB_MODE_SELECT, 0, "<h", c.IP_SUB_MODE_LINEAR)[0] == 0x60
    assert _download(bus, 1, c.MODES_OF_OPERATION, 0, "<b", c.MODE_IP)[0] == 0x60
    assert _download(bus, 1, c.RPDO1_MAPPING, 2, "<I", c.rpdo1_mapping(c.MODE_IP)[1])[0] == 0x60


def test_ip_data_record_takes_effect_at_sync_only_while_enable_ip_mode_is_set(bus_and_drives):
    bus, service = bus_and_drives
    send = lambda cob, data: bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
    assert _download(bus, 1, c.RPDO1_MAPPING, 2, "<I", c.rpdo1_mapping(c.MODE_IP)[1])[0] == 0x60
    _enable_node_1(bus, c.MODE_IP)
    drive, arm = service.drives.by_node[1], service.plant.arm
    assert drive.power_state == c.PowerState.OPERATION_ENABLED and drive.mode == c.MODE_IP
    counts = 2000
    send(0x201, c.pack_rpdo1(c.CONTROLWORD_ENABLE_OPERATION, counts, c.MODE_IP))  # bit 4 clear: IP inactive
    time.sleep(0.02)
    send(0x080, b"")
    statusword, _, mode = c.unpack_tpdo1(_expect(bus, 0x181))
    assert mode == c.MODE_IP and not c.ip_mode_active(statusword)
    assert arm.target_rad[0] == pytest.approx(0.0)  # the record is not interpolated while inactive
    send(0x201, c.pack_rpdo1(c.CONTROLWORD_ENABLE_OPERATION | c.CONTROLWORD_ENABLE_IP_MODE, counts, c.MODE_IP))
    time.sleep(0.02)
    assert drive.ip_record_counts == counts and drive.rpdo_target_counts != counts  # mapped to 0x60C1:01
    assert arm.target_rad[0] == pytest.approx(0.0)  # not yet: waits for SYNC
    send(0x080, b"")
    statusword, _, _ = c.unpack_tpdo1(_expect(bus, 0x181))
    assert c.ip_mode_active(statusword)
    assert arm.target_rad[0] == pytest.approx(counts / drive.counts_per_rad)
    # Linear interpolation from the previous set-point over the interpolation period 0x60C2.
    assert arm.ramp_duration_s[0] == pytest.approx(drive.interpolation_period_s())


def test_an_ip_record_the_arm_cannot_follow_is_a_following_error(bus_and_drives):
    bus, service = bus_and_drives
    send = lambda cob, data: bus.send(can.Message(arbitration_id=cob, data=data, is_extended_id=False))
    assert _download(bus, 1, c.RPDO1_MAPPING, 2, "<I", c.rpdo1_mapping(c.MODE_IP)[1])[0] == 0x60
    _enable_node_1(bus, c.MODE_IP)
    drive = service.drives.by_node[1]
    jump = round(0.3 * drive.counts_per_rad)  # 0.3 rad in one 4 ms period, window 0.05 rad (0x6065)
    send(0x201, c.pack_rpdo1(c.CONTROLWORD_ENABLE_OPERATION | c.CONTROLWORD_ENABLE_IP_MODE, jump, c.MODE_IP))
    time.sleep(0.02)
    send(0x080, b"")
    code, register = struct.unpack_from("<HB", _expect(bus, 0x081))  # EMCY
    assert (code, register) == (c.ERROR_FOLLOWING, 0x01)
    assert drive.power_state == c.PowerState.FAULT and not drive.ip_active
    assert service.plant.arm.following_error_faults == 1
