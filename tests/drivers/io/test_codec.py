"""I/O codec properties."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from drivers.errors import ProtocolError
from drivers.io import codec
from drivers.io.config import IOConfig


@given(st.dictionaries(st.integers(0, 200), st.booleans(), max_size=30))
def test_runs_cover_every_write_once_with_consecutive_addresses(values):
    runs = codec.runs(values)
    flattened = {first + i: v for first, vs in runs for i, v in enumerate(vs)}
    assert flattened == values
    # runs are maximal: no two touch each other
    assert all(a + len(vs) < b for (a, vs), (b, _) in zip(runs, runs[1:]))


def test_a_remapped_input_block_decodes_by_name():
    cfg = IOConfig(inputs={"vacuum_1": 20, "vacuum_2": 21, "vacuum_3": 22, "vacuum_4": 23, "estop_healthy": 30, "spare": 31})
    first, count = codec.block(cfg.inputs)
    assert (first, count) == (20, 12)
    bits = [False] * count
    bits[2] = bits[10] = True
    inputs = codec.decode_inputs(cfg.inputs, first, bits)
    assert inputs.vacuum == (False, False, True, False)
    assert inputs.estop_healthy and not inputs.door_closed and inputs["spare"] is False


def test_a_short_block_is_a_protocol_error():
    with pytest.raises(ProtocolError, match=r"discrete input 8 \(reset_button\) missing"):
        codec.decode_inputs(IOConfig().inputs, 0, [False] * 8)
