"""Modbus replies from a hostile device, and register values into the codecs.

Wire: a peer on TCP (127.0.0.1) and on a pty (RTU) answers each request of
:class:`drivers.modbus_transport.ModbusTransport` with the *correct* reply
for that request (transaction id, unit id, byte count, CRC), then mutated:
bytes flipped, cut, inserted, on the whole frame or on the PDU with the
framing (MBAP length, CRC) recomputed so that pymodbus' PDU decoding is
reached.  Allowed: the asked values (exactly the peer's when the reply was not
mutated), or ProtocolError / DriverTimeoutError / DeviceFaultError /
NotConnectedError, within timeout × attempts.  Pure random bytes are fuzzed by
tests/drivers/test_modbus_transport.py::test_random_bytes_off_the_wire_are_always_a_driver_error.

Codecs: random register blocks (any int, any block start) into
``drivers.conveyor.codec.decode_status`` and random bit blocks into
``drivers.io.codec.decode_inputs``: a decoded value or ProtocolError; words
round-trip through the encoders.
"""

from __future__ import annotations

import os
import select
import socket
import struct
import threading
import time
import tty

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from cellctl.errors import DeviceFaultError, DriverTimeoutError, NotConnectedError, ProtocolError
from drivers.conveyor import codec as conveyor_codec
from drivers.conveyor.config import ConveyorRegisterMap
from drivers.io import codec as io_codec
from drivers.modbus_transport import ModbusTransport
from tests.fuzz.budget import fuzz_settings
from tests.fuzz.imagefiles import mutated

WIRE_ERRORS = (ProtocolError, DriverTimeoutError, DeviceFaultError, NotConnectedError)
TIMEOUT_S = 0.05


def crc16(data: bytes) -> bytes:
    """Modbus RTU CRC (polynomial 0xA001, initial 0xFFFF), low byte first.

    >>> crc16(bytes.fromhex("01030000000A")).hex()
    'c5cd'
    """
    crc = 0xFFFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
    return struct.pack("<H", crc)


def reply_pdu(request_pdu: bytes, registers: list[int], bits: list[bool]) -> bytes:
    """The correct response PDU to a request PDU (FC 1, 2, 3, 4, 5, 6, 15, 16)."""
    function = request_pdu[0]
    if function in (3, 4):
        count = struct.unpack(">H", request_pdu[3:5])[0]
        words = (registers * (count // max(1, len(registers)) + 1))[:count]
        return bytes([function, 2 * count]) + struct.pack(f">{count}H", *words)
    if function in (1, 2):
        count = struct.unpack(">H", request_pdu[3:5])[0]
        values = (bits * (count // max(1, len(bits)) + 1))[:count]
        packed = bytes(sum(1 << i for i, b in enumerate(values[k : k + 8]) if b) for k in range(0, count, 8))
        return bytes([function, len(packed)]) + packed
    if function in (5, 6):
        return request_pdu[:5]
    return request_pdu[:5]  # 15, 16: function, address, quantity


class MutatingPeer:
    """A Modbus device that answers correctly, then applies ``self.mutate`` to its reply."""

    def __init__(self, kind: str) -> None:
        self.kind = kind
        self.registers: list[int] = [0]
        self.bits: list[bool] = [False]
        self.mutate = None  # (whole_frame: bool, function: bytes -> bytes) or None
        self._stop = threading.Event()
        if kind == "tcp":
            self._listener = socket.socket()
            self._listener.bind(("127.0.0.1", 0))
            self._listener.listen()
            self.url = f"tcp://127.0.0.1:{self._listener.getsockname()[1]}"
            self._master = self._slave = None
        else:
            self._listener = None
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.url = f"rtu://{os.ttyname(self._slave)}?baudrate=115200"
        self._thread = threading.Thread(target=self._run, name="cellctl-test-mutating-peer", daemon=True)
        self._thread.start()

    def reply(self, request: bytes) -> bytes:
        if self.kind == "tcp":
            header, pdu = request[:7], request[7:]
        else:
            header, pdu = request[:1], request[1:-2]
        if not pdu:
            return b""
        body = reply_pdu(pdu, self.registers, self.bits)
        whole, change = self.mutate or (True, lambda data: data)
        if not whole:
            body = change(body)
        if self.kind == "tcp":
            frame = header[:4] + struct.pack(">H", len(body) + 1) + header[6:7] + body
        else:
            frame = header + body + crc16(header + body)
        return change(frame) if whole else frame

    def _run(self) -> None:
        conns: list[socket.socket] = []
        while not self._stop.is_set():
            fds = conns + ([self._listener] if self._listener else [self._master])
            ready, _, _ = select.select(fds, [], [], 0.02)
            for r in ready:
                if r is self._listener:
                    conns.append(self._listener.accept()[0])
                elif r is self._master:
                    time.sleep(0.002)  # the whole RTU request (8+ bytes at 115200 Bd)
                    try:
                        request = os.read(self._master, 512)
                        os.write(self._master, self.reply(request))
                    except OSError:
                        pass
                else:
                    try:
                        request = r.recv(512)
                    except OSError:
                        request = b""
                    if not request:
                        conns.remove(r)
                        r.close()
                        continue
                    try:
                        r.sendall(self.reply(request))
                    except OSError:
                        pass
        for conn in conns:
            conn.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        if self._listener is not None:
            self._listener.close()
        for fd in (self._slave, self._master):
            if fd is not None:
                os.close(fd)


@pytest.fixture(params=["tcp", "rtu"])
def wire(request):
    peer = MutatingPeer(request.param)
    link = ModbusTransport(peer.url, timeout_s=TIMEOUT_S, retries=0, name="fuzz")
    try:
        yield peer, link
    finally:
        link.close()
        peer.close()


OPERATIONS = ["input_registers", "holding_registers", "discrete_inputs", "coils",
              "write_register", "write_registers", "write_coil", "write_coils"]


def _call(link: ModbusTransport, operation: str, count: int):
    if operation == "input_registers":
        return link.read_input_registers(0, count)
    if operation == "holding_registers":
        return link.read_holding_registers(3, count)
    if operation == "discrete_inputs":
        return link.read_discrete_inputs(0, count)
    if operation == "coils":
        return link.read_coils(8, count)
    if operation == "write_register":
        return link.write_registers(1, [count])
    if operation == "write_registers":
        return link.write_registers(1, list(range(count + 1)))
    if operation == "write_coil":
        return link.write_coils(2, [True])
    return link.write_coils(2, [bool(i % 2) for i in range(count + 1)])


def _expected(peer: MutatingPeer, operation: str, count: int):
    if operation in ("input_registers", "holding_registers"):
        return (peer.registers * count)[:count]
    if operation in ("discrete_inputs", "coils"):
        return (peer.bits * count)[:count]
    return None


@fuzz_settings(60, deadline_ms=None)
@given(
    operation=st.sampled_from(OPERATIONS),
    count=st.integers(1, 12),
    registers=st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=12),
    bits=st.lists(st.booleans(), min_size=1, max_size=12),
    whole_frame=st.booleans(),
    mutation=st.none() | st.data(),
)
@example(operation="input_registers", count=5, registers=[1, 2, 3, 4, 5], bits=[True], whole_frame=True, mutation=None)
def test_mutated_replies_are_values_or_driver_errors(wire, operation, count, registers, bits, whole_frame, mutation):
    peer, link = wire
    peer.registers, peer.bits = registers, bits
    if mutation is None:
        peer.mutate = None
    else:
        edits = mutation.draw(st.lists(st.tuples(st.integers(0, 300), st.integers(0, 255), st.sampled_from(
            ["flip", "cut", "insert", "truncate"])), min_size=1, max_size=3))

        def change(data: bytes, edits=edits) -> bytes:
            out = bytearray(data)
            for at, value, kind in edits:
                at %= len(out) + 1
                if kind == "flip" and out:
                    out[min(at, len(out) - 1)] ^= value or 1
                elif kind == "cut":
                    del out[at : at + 1 + value % 4]
                elif kind == "insert":
                    out[at:at] = bytes([value])
                else:
                    del out[at:]
            return bytes(out)

        peer.mutate = (whole_frame, change)
    # An unmutated reply must come back: give it time on a loaded machine (an RTU
    # reply can take 50 ms there); mutated ones keep the short timeout.
    link.timeout_s = 1.0 if mutation is None else TIMEOUT_S
    t0 = time.monotonic()
    try:
        result = _call(link, operation, count)
    except WIRE_ERRORS:
        assert mutation is not None, f"an unmutated {operation} reply was refused"
    else:
        expected = _expected(peer, operation, count)
        if expected is not None:
            assert len(result) == count
            assert all(0 <= v <= 0xFFFF for v in result) if "registers" in operation else True
            if mutation is None:
                assert result == expected
    # One attempt: the per-attempt timeout plus the time to reconnect and to be scheduled.
    assert time.monotonic() - t0 < link.timeout_s + 0.5


# -- codecs --------------------------------------------------------------------------------------
words = st.integers(-(2**20), 2**20) | st.integers(0, 0xFFFF)


@fuzz_settings(400)
@given(st.integers(0, 8), st.lists(words, max_size=10), st.booleans())
@example(0, [0, 0, 0, 0, 70000], True)  # a fault code that is no 16-bit word
def test_conveyor_status_from_any_block_is_decoded_or_a_protocol_error(first, registers, high_first):
    m = ConveyorRegisterMap(position_high_word_first=high_first)
    try:
        status = conveyor_codec.decode_status(m, first, registers)
    except ProtocolError as err:
        assert "register" in str(err)
        return
    # Decoded: every word it used was in the block and 16-bit.
    assert 0 <= status.position_counts < 2**32 and 0 <= status.fault_code <= 0xFFFF
    assert -0x8000 <= status.speed_mm_s <= 0x7FFF


@fuzz_settings(300)
@given(st.integers(-0x8000, 0x7FFF), st.integers(0, 2**32 - 1), st.integers(0, 0xFFFF), st.integers(0, 0xFFFF),
       st.booleans())
def test_conveyor_status_round_trip(speed, counts, status_word, fault, high_first):
    m = ConveyorRegisterMap(position_high_word_first=high_first)
    registers = [status_word, conveyor_codec.from_int16(speed), *conveyor_codec.split_uint32(counts, high_first), fault]
    status = conveyor_codec.decode_status(m, 0, registers)
    assert (status.speed_mm_s, status.position_counts, status.fault_code) == (speed, counts, fault)
    assert status.running == bool(status_word & (1 << m.status_bits.running))


@fuzz_settings(300)
@given(st.dictionaries(st.sampled_from(["vacuum_1", "vacuum_2", "vacuum_3", "vacuum_4", "estop_healthy",
                                        "door_closed", "x_extra"]), st.integers(0, 20), min_size=1),
       st.integers(0, 20), st.lists(st.booleans() | st.integers(0, 3), max_size=24))
def test_io_inputs_from_any_block_are_decoded_or_a_protocol_error(input_map, first, bits):
    try:
        inputs = io_codec.decode_inputs(input_map, first, bits)
    except ProtocolError as err:
        assert "missing from a block" in str(err)
        return
    for name, address in input_map.items():
        assert inputs[name] == bool(bits[address - first])
    assert len(inputs.vacuum) == io_codec.PAD_COUNT


@fuzz_settings(300)
@given(st.dictionaries(st.integers(0, 40), st.booleans(), max_size=20))
def test_io_coil_runs_round_trip(values):
    runs = io_codec.runs(values)
    flat = {first + i: value for first, run in runs for i, value in enumerate(run)}
    assert flat == values
    assert all(a + len(r) < b for (a, r), (b, _) in zip(runs, runs[1:]))  # maximal runs
