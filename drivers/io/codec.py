"""I/O coupler codec: named signals ↔ coil/discrete-input bits.  No I/O.

>>> from drivers.io.config import IOConfig
>>> cfg = IOConfig()
>>> block(cfg.inputs)
(0, 9)
>>> bits = [True, True, False, True, True, True, True, False, False]
>>> ins = decode_inputs(cfg.inputs, 0, bits)
>>> ins.vacuum, ins.all_vacuum, ins.estop_healthy, ins.door_closed, ins.start_button
((True, True, False, True), False, True, True, False)
>>> runs({0: True, 1: True, 3: False, 2: True, 9: True})
[(0, [True, True, True, False]), (9, [True])]
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from drivers.errors import ProtocolError

PAD_COUNT = 4


@dataclass(frozen=True)
class IOInputs:
    """One snapshot of the coupler's inputs (1 = vacuum / pressure OK / healthy / closed / pressed)."""

    vacuum: tuple[bool, bool, bool, bool]
    air_pressure_ok: bool
    estop_healthy: bool
    door_closed: bool
    start_button: bool
    reset_button: bool
    signals: Mapping[str, bool] = field(default_factory=dict)  # every named input, extras included

    @property
    def all_vacuum(self) -> bool:
        return all(self.vacuum)

    def __getitem__(self, name: str) -> bool:
        return self.signals[name]


def block(addresses: Mapping[str, int]) -> tuple[int, int]:
    """(first address, count) of one read covering every named signal."""
    values = list(addresses.values())
    return min(values), max(values) - min(values) + 1


def decode_inputs(input_map: Mapping[str, int], first: int, bits: Sequence[bool]) -> IOInputs:
    """Named inputs from a block of discrete inputs starting at ``first``."""
    signals: dict[str, bool] = {}
    for name, address in input_map.items():
        index = address - first
        if not 0 <= index < len(bits):
            raise ProtocolError(f"discrete input {address} ({name}) missing from a block of {len(bits)}")
        signals[name] = bool(bits[index])

    def get(name: str) -> bool:
        return signals.get(name, False)

    return IOInputs(
        vacuum=tuple(get(f"vacuum_{pad}") for pad in range(1, PAD_COUNT + 1)),  # type: ignore[arg-type]
        air_pressure_ok=get("air_pressure_ok"),
        estop_healthy=get("estop_healthy"),
        door_closed=get("door_closed"),
        start_button=get("start_button"),
        reset_button=get("reset_button"),
        signals=signals,
    )


def runs(values_by_address: Mapping[int, bool]) -> list[tuple[int, list[bool]]]:
    """Group coil writes into runs of consecutive addresses (one FC 15 write each)."""
    result: list[tuple[int, list[bool]]] = []
    for address in sorted(values_by_address):
        if result and result[-1][0] + len(result[-1][1]) == address:
            result[-1][1].append(bool(values_by_address[address]))
        else:
            result.append((address, [bool(values_by_address[address])]))
    return result
