"""Conveyor codec properties (the doctests show the documented examples)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.errors import ProtocolError
from drivers.conveyor import codec
from drivers.conveyor.config import ConveyorRegisterMap

uint32 = st.integers(0, codec.UINT32_SPAN - 1)


@given(uint32, st.booleans())
def test_split_and_join_are_inverse_in_both_word_orders(value, high_first):
    words = codec.split_uint32(value, high_first)
    assert all(0 <= w <= 0xFFFF for w in words)
    assert codec.join_uint32(*words, high_word_first=high_first) == value


@given(uint32, st.integers(-(2**31) + 1, 2**31 - 1))
def test_counts_delta_undoes_a_wrapped_move(start, travel):
    end = (start + travel) % codec.UINT32_SPAN
    assert codec.counts_delta(start, end) == travel


@given(st.integers(-0x8000, 0x7FFF))
def test_int16_round_trip(value):
    assert codec.to_int16(codec.from_int16(value)) == value


@given(st.booleans(), st.booleans(), st.booleans())
def test_control_word_sets_exactly_the_configured_bits(run, reverse, reset):
    bits = ConveyorRegisterMap(control_bits={"run": 4, "reverse": 9, "fault_reset": 15}).control_bits
    word = codec.build_control_word(bits, run=run, reverse=reverse, fault_reset=reset)
    assert word == (run << 4) | (reverse << 9) | (reset << 15)


def test_a_remapped_status_block_decodes_from_its_own_addresses():
    m = ConveyorRegisterMap(status_word=10, actual_speed=11, position=12, fault_code=14, position_high_word_first=False,
                            status_bits={"running": 2, "at_speed": 3, "fault": 4, "remote_enabled": 5})
    first, count = m.input_block()
    assert (first, count) == (10, 5)
    low, high = codec.split_uint32(54321, high_word_first=False)
    status = codec.decode_status(m, first, [0b110100, codec.from_int16(-120), low, high, 2])
    assert (status.running, status.at_speed, status.fault, status.remote_enabled) == (True, False, True, True)
    assert status.speed_mm_s == -120 and status.position_mm == pytest.approx(5432.1) and status.fault_code == 2


def test_a_short_block_is_a_protocol_error():
    with pytest.raises(ProtocolError, match="input register 3 missing from a block of 3"):
        codec.decode_status(ConveyorRegisterMap(), 0, [0, 0, 0])
