"""Conveyor register codec: Modbus words ↔ typed values.  No I/O.

The map (addresses, bits, scale) comes from
:class:`drivers.conveyor.config.ConveyorRegisterMap`; the defaults are those of
``docs/protocols.md``.

>>> from drivers.conveyor.config import ConveyorRegisterMap
>>> m = ConveyorRegisterMap()
>>> build_control_word(m.control_bits, run=True, reverse=True)
3
>>> build_control_word(m.control_bits, fault_reset=True)
128
>>> split_uint32(123456789)
(1883, 52501)
>>> join_uint32(1883, 52501)
123456789
>>> regs = [0b1000_0011, 250, *split_uint32(12345), 0]   # status, speed, position, fault
>>> s = decode_status(m, 0, regs)
>>> (s.running, s.at_speed, s.fault, s.remote_enabled, s.speed_mm_s, s.position_mm)
(True, True, False, True, 250.0, 1234.5)
>>> comm_timeout_to_counts(0.5), comm_timeout_to_counts(None)   # 10 ms per count, 0 = off
(50, 0)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from drivers.errors import ProtocolError

UINT32_SPAN = 1 << 32

# Holding register comm_timeout: the drive's communication-loss watchdog in
# counts of 10 ms (0.01 … 655.35 s); 0 = off, the drive's factory default.
COMM_TIMEOUT_S_PER_COUNT = 0.01
# Latched when the watchdog expires while the belt runs (ramp stop first).
# 0x7520: the CiA 402 / CiA 301 error code "communication: serial interface",
# as VFDs report a Modbus communication loss.
FAULT_COMMUNICATION_LOSS = 0x7520

# Fault codes of the simulated drive (input register fault_code); a real VFD
# documents its own, they are shown as "fault <n>" when not in this table.
FAULT_CODES: dict[int, str] = {
    1: "overcurrent",
    2: "motor overtemperature",
    3: "belt slip (encoder does not follow the motor)",
    4: "motor stalled",
    5: "supply undervoltage",
    6: "safe torque off (E-stop chain open)",
    FAULT_COMMUNICATION_LOSS: "communication loss (no request within comm_timeout; belt ramped to a stop)",
}


@dataclass(frozen=True)
class ConveyorStatus:
    """What the drive reports (status word, actual speed, position, fault code)."""

    running: bool
    at_speed: bool
    fault: bool
    remote_enabled: bool
    speed_mm_s: float  # signed: negative when running in reverse
    position_mm: float  # encoder position, wraps at 2**32 counts
    position_counts: int
    fault_code: int


@dataclass(frozen=True)
class ConveyorFault:
    code: int
    description: str

    def __str__(self) -> str:
        return f"fault {self.code} ({self.description})"


def fault_from_code(code: int) -> ConveyorFault:
    """The fault with its description.

    >>> str(fault_from_code(3))
    'fault 3 (belt slip (encoder does not follow the motor))'
    >>> fault_from_code(77).description
    'not in the fault table of this driver'
    """
    return ConveyorFault(code, FAULT_CODES.get(code, "not in the fault table of this driver"))


def comm_timeout_to_counts(timeout_s: float | None) -> int:
    """Register value of a communication-loss timeout (None = watchdog off).

    >>> comm_timeout_to_counts(2.0), comm_timeout_to_counts(0.014)
    (200, 1)
    >>> comm_timeout_to_counts(0.001)
    Traceback (most recent call last):
    ...
    ValueError: comm_timeout 0.001 s outside 0.01 … 655.35 s (10 ms per count)
    """
    if timeout_s is None:
        return 0
    counts = round(timeout_s / COMM_TIMEOUT_S_PER_COUNT)
    if not 1 <= counts <= 0xFFFF:
        raise ValueError(f"comm_timeout {timeout_s:g} s outside 0.01 … 655.35 s (10 ms per count)")
    return counts


def comm_timeout_from_counts(counts: int) -> float | None:
    """Inverse of :func:`comm_timeout_to_counts`: seconds, None when 0 (off).

    >>> comm_timeout_from_counts(50), comm_timeout_from_counts(0)
    (0.5, None)
    """
    return counts * COMM_TIMEOUT_S_PER_COUNT if counts else None


def stop_at_eye_value(eye_address: int | None) -> int:
    """Holding register stop_at_eye for the photo-eye at discrete input ``eye_address`` (None = off).

    >>> stop_at_eye_value(1), stop_at_eye_value(None)
    (2, 0)
    """
    return 0 if eye_address is None else eye_address + 1


def edges_since(before: int, after: int) -> int:
    """Rising edges counted between two reads of a uint16 edge counter (it wraps).

    >>> edges_since(7, 8), edges_since(65535, 1), edges_since(4, 4)
    (1, 2, 0)
    """
    return (after - before) & 0xFFFF


def bit(word: int, number: int) -> bool:
    """Bit ``number`` of ``word``.

    >>> bit(0b1000, 3), bit(0b1000, 2)
    (True, False)
    """
    return bool((word >> number) & 1)


def build_control_word(bits, *, run: bool = False, reverse: bool = False, fault_reset: bool = False) -> int:
    """Control word from flags; ``bits`` is a :class:`ControlBits`."""
    return (int(run) << bits.run) | (int(reverse) << bits.reverse) | (int(fault_reset) << bits.fault_reset)


def split_uint32(value: int, high_word_first: bool = True) -> tuple[int, int]:
    """Two 16-bit registers of an unsigned 32-bit value.

    >>> split_uint32(0x12345678, high_word_first=False)
    (22136, 4660)
    >>> split_uint32(-1)
    Traceback (most recent call last):
    ...
    ValueError: -1 is not a uint32
    """
    if not 0 <= value < UINT32_SPAN:
        raise ValueError(f"{value} is not a uint32")
    high, low = value >> 16, value & 0xFFFF
    return (high, low) if high_word_first else (low, high)


def join_uint32(first: int, second: int, high_word_first: bool = True) -> int:
    """Inverse of :func:`split_uint32`; words outside 0..65535 are a ProtocolError.

    >>> join_uint32(0x5678, 0x1234, high_word_first=False) == 0x12345678
    True
    """
    for word in (first, second):
        if not 0 <= word <= 0xFFFF:
            raise ProtocolError(f"register value {word} is not a 16-bit word")
    high, low = (first, second) if high_word_first else (second, first)
    return (high << 16) | low


def to_int16(word: int) -> int:
    """Signed value of a 16-bit word (two's complement).

    >>> to_int16(65535), to_int16(300)
    (-1, 300)
    """
    return word - 0x10000 if word & 0x8000 else word


def from_int16(value: int) -> int:
    """16-bit word of a signed value.

    >>> from_int16(-1), from_int16(300)
    (65535, 300)
    """
    if not -0x8000 <= value <= 0x7FFF:
        raise ValueError(f"{value} does not fit an int16")
    return value & 0xFFFF


def counts_delta(start: int, end: int) -> int:
    """Signed travel in counts from ``start`` to ``end`` across the uint32 wrap.

    >>> counts_delta(UINT32_SPAN - 10, 5)
    15
    >>> counts_delta(5, UINT32_SPAN - 10)
    -15
    """
    delta = (end - start) % UINT32_SPAN
    return delta - UINT32_SPAN if delta >= UINT32_SPAN // 2 else delta


def position_to_counts(position_mm: float, mm_per_count: float) -> int:
    """Encoder counts (uint32, wrapped) of a position in mm.

    >>> position_to_counts(1234.5, 0.1), position_to_counts(-0.1, 0.1) == UINT32_SPAN - 1
    (12345, True)
    """
    return round(position_mm / mm_per_count) % UINT32_SPAN


def decode_status(register_map, first_address: int, registers: Sequence[int]) -> ConveyorStatus:
    """Decode one block of input registers that starts at ``first_address``."""
    m = register_map

    def word(address: int) -> int:
        index = address - first_address
        if not 0 <= index < len(registers):
            raise ProtocolError(f"input register {address} missing from a block of {len(registers)}")
        value = int(registers[index])
        if not 0 <= value <= 0xFFFF:
            raise ProtocolError(f"input register {address} = {value} is not a 16-bit word")
        return value

    status = word(m.status_word)
    counts = join_uint32(word(m.position), word(m.position + 1), m.position_high_word_first)
    b = m.status_bits
    return ConveyorStatus(
        running=bit(status, b.running),
        at_speed=bit(status, b.at_speed),
        fault=bit(status, b.fault),
        remote_enabled=bit(status, b.remote_enabled),
        speed_mm_s=float(to_int16(word(m.actual_speed))),
        position_mm=counts * m.position_mm_per_count,
        position_counts=counts,
        fault_code=word(m.fault_code),
    )
