"""SLCAN (Lawicel ASCII) lines from a hostile peer.

Three parsers: the simulated adapter's codec (``sim_backends.canopen.slcan``),
the simulated adapter itself on a pty (``SlcanPtyPort``, the host's bytes),
and the controller's side, python-can's slcan parser as the driver wraps it
(``drivers.servo.canopen_link.TolerantSlcanBus``) fed through pyserial's
``loop://`` port.  Allowed outcomes: a frame that is exactly what the line
says, ``ValueError`` from the codec (documented there), a counted garbage
line in the adapter and the bus — never another exception, never a hang.
"""

from __future__ import annotations

import os
import re
import select
import time
import tty

import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from drivers.servo.canopen_link import TolerantSlcanBus
from sim_backends.canopen.ports import SlcanPtyPort
from sim_backends.canopen.slcan import LineSplitter, encode_frame, parse_frame
from tests.fuzz.budget import fuzz_settings

HEX = "0123456789ABCDEFabcdef"
# A standard or extended data/remote frame exactly as Lawicel defines it.
CANONICAL = re.compile(
    r"t[0-7][0-9A-Fa-f]{2}([0-8])((?:[0-9A-Fa-f]{2})*)|T[01][0-9A-Fa-f]{7}([0-8])((?:[0-9A-Fa-f]{2})*)"
    r"|r[0-7][0-9A-Fa-f]{2}[0-8]|R[01][0-9A-Fa-f]{7}[0-8]"
)

frames = st.tuples(st.integers(0, 0x7FF), st.binary(max_size=8))
# Lines near the grammar: a frame letter and mostly hex, with a few mistakes.
near_lines = st.builds(
    lambda head, body: head + body,
    st.sampled_from("tTrRdDbBxzZOCSVNF"),
    st.text(alphabet=HEX + "GZ _-+\x00\xff\u0663 \n\a", max_size=30),
)
any_lines = near_lines | st.text(max_size=40)


def _encoded(frame) -> str:
    return encode_frame(*frame).decode("ascii").rstrip("\r")


# -- the simulated adapter's codec ------------------------------------------------------
@fuzz_settings(200)
@given(frames)
def test_codec_round_trip(frame):
    assert parse_frame(_encoded(frame)) == frame


@fuzz_settings(600)
@given(any_lines | frames.map(_encoded).flatmap(lambda s: st.integers(0, len(s)).map(lambda n: s[:n])))
@example("t\u0663\u0663\u066308")  # Arabic-Indic digits are str.isdigit() but not hex
@example("t12\u00b2")  # superscript two: isdigit() true, int() refuses it
def test_codec_refuses_with_value_error_only(line):
    try:
        cob_id, data = parse_frame(line)
    except ValueError as err:
        assert str(err).startswith("SLCAN frame")
        return
    # Accepted: the line must be the canonical encoding of what came out.
    assert 0 <= cob_id <= 0x7FF and len(data) <= 8
    assert _encoded((cob_id, data)).upper() == line.upper()


@fuzz_settings(400)
@given(st.lists(st.binary(max_size=80), max_size=8))
def test_line_splitter_keeps_lines_short_and_loses_no_complete_line(chunks):
    splitter = LineSplitter()
    lines = [line for chunk in chunks for line in splitter.feed(chunk)]
    stream = b"".join(chunks)
    for line in lines:
        assert "\r" not in line
    # Every CR-terminated line shorter than the limit comes out (BEL/LF removed).
    expected = [seg.replace(b"\n", b"").replace(b"\a", b"") for seg in stream.split(b"\r")[:-1]]
    short = [seg.decode("ascii", "replace") for seg in expected if len(seg) <= LineSplitter.MAX_LINE]
    got = iter(lines)
    assert all(any(line == want for line in got) for want in short)
    assert len(splitter._buffer) <= LineSplitter.MAX_LINE


# -- the simulated adapter on a pty: the host's bytes --------------------------------------
@pytest.fixture
def adapter():
    port = SlcanPtyPort()
    fd = os.open(port.path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    try:
        yield port, fd
    finally:
        os.close(fd)
        port.close()


def _drain(fd: int) -> bytes:
    out = b""
    while select.select([fd], [], [], 0)[0]:
        try:
            chunk = os.read(fd, 4096)
        except BlockingIOError:
            break
        if not chunk:
            break
        out += chunk
    return out


@fuzz_settings(150, deadline_ms=None)
@given(st.lists(frames, max_size=3), st.lists(any_lines, max_size=4))
@example([], ["O\n"])  # 'O' once LF is dropped: a command, not garbage
def test_adapter_forwards_good_frames_and_answers_bel_to_garbage(adapter, good, garbage):
    port, fd = adapter
    port.is_open = True
    _drain(fd)
    before = port.malformed_lines
    payload = b"".join(encode_frame(*f) for f in good)
    def seen(line: str) -> str:  # the line as the adapter sees it: LF and BEL dropped
        return line.replace("\n", "").replace("\a", "")

    bad = [line for line in garbage if "\r" not in line and not CANONICAL.fullmatch(seen(line))
           and seen(line) not in ("O", "L", "C", "V", "v", "N", "F", "Z0") and not re.fullmatch(r"S[0-8]", seen(line))
           and len(line.encode("utf-8")) <= LineSplitter.MAX_LINE]
    for line in bad:
        payload += line.encode("utf-8") + b"\r"
    os.write(fd, payload)
    received = []
    deadline = time.monotonic() + 1.0
    while len(received) < len(good) and time.monotonic() < deadline:
        frame = port.recv(0.02)
        if frame is not None:
            received.append(frame)
    while port.recv(0.01) is not None:  # the garbage after the frames
        pass
    assert received == good
    replies = _drain(fd)
    assert replies.count(b"z\r") == len(good)
    # Lines that reduce to empty (only BEL/LF) are ignored; every other bad one is counted.
    nonempty = [line for line in bad if seen(line)]
    assert port.malformed_lines - before == len(nonempty)


# -- the controller's side: python-can's parser as the driver uses it -------------------------
@pytest.fixture
def loop_bus():
    garbage: list[str] = []
    bus = TolerantSlcanBus(channel="loop://", sleep_after_open=0, on_garbage=garbage.append)
    bus.serialPortOrig.reset_input_buffer()  # the "O\r" the bus wrote to its own loop
    # The first line after opening is taken as a previous reader's tail (dropped
    # silently): one empty line syncs the fresh port, so every example counts.
    bus.serialPortOrig.write(b"\r")
    bus.recv(timeout=0)
    try:
        yield bus, garbage
    finally:
        bus.shutdown()


def _receive_all(bus) -> list:
    messages = []
    for _ in range(64):
        if not bus.serialPortOrig.in_waiting and not bus._buffer:
            break
        msg = bus.recv(timeout=0)
        if msg is not None:
            messages.append(msg)
    return messages


@fuzz_settings(150)
@given(frames)
def test_bus_round_trip(loop_bus, frame):
    bus, garbage = loop_bus
    bus.serialPortOrig.write(encode_frame(*frame))
    (msg,) = _receive_all(bus)
    assert (msg.arbitration_id, bytes(msg.data), msg.dlc) == (frame[0], frame[1], len(frame[1]))
    assert not garbage


@fuzz_settings(600)
@given(near_lines | st.binary(max_size=40).map(lambda b: b.decode("latin-1")))
@example("t1238AB")  # announces 8 bytes, carries 1: a truncated SDO reply must not reach canopen
@example("t 120")  # int(" 12", 16) == 18: whitespace is no identifier
@example("t1_20")  # int("1_2", 16) == 18: nor is an underscore
@example("d1230")  # CAN FD is not used on this bus
def test_bus_passes_only_what_the_line_says(loop_bus, line):
    bus, garbage = loop_bus
    bus.serialPortOrig.write(line.encode("latin-1", "replace").replace(b"\r", b"") + b"\r")
    messages = _receive_all(bus)
    text = line.replace("\r", "")
    match = CANONICAL.fullmatch(text)
    if match is None:
        assert messages == [], f"{text!r} is not an SLCAN frame but became {messages}"
        if text and text[0] in "tTrRdDbBx":
            assert garbage, f"{text!r} was dropped without being counted"
        return
    dlc = int(match.group(1) or match.group(3) or text[-1])
    payload = match.group(2) or match.group(4) or ""
    if text[0] in "tT" and len(payload) != 2 * dlc:
        assert messages == [] and garbage, f"{text!r}: {dlc} bytes announced, {len(payload) // 2} given"
        return
    (msg,) = messages
    assert msg.dlc == dlc and msg.is_extended_id == (text[0] in "TR")
    assert bytes(msg.data) == bytes.fromhex(payload)


def test_a_previous_readers_half_frame_at_open_is_dropped_not_reported():
    """A killed controller leaves a frame half read in the port: the next one's
    first line is that frame's tail, which says nothing about the bus."""
    garbage: list[str] = []
    bus = TolerantSlcanBus(channel="loop://", sleep_after_open=0, on_garbage=garbage.append)
    try:
        port = bus.serialPortOrig
        port.reset_input_buffer()  # the "O\r" the bus wrote to its own loop
        port.write(b"020008\r" + encode_frame(0x701, b"\x05"))
        received = _receive_all(bus)
        assert [(m.arbitration_id, bytes(m.data)) for m in received] == [(0x701, b"\x05")]
        assert garbage == []
        port.write(b"t1238AB\r")  # after the first line, garbage is garbage again
        _receive_all(bus)
        assert len(garbage) == 1
    finally:
        bus.shutdown()
