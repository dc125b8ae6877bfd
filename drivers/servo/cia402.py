"""CiA 402 (drives and motion control) codec for the PA-10 joint drives: no I/O.

Everything the master and the simulated drives must agree on lives here:
object indexes, controlword commands, the power state machine (statusword
decoding and the drive-side transition table), the PDO layouts, the SDO
expedited frames and the unit conversion between radians and encoder counts.

Power state from the statusword (CiA 402 table "state coding", mask bits 0-3, 5, 6):

>>> decode_state(0x0250).name, decode_state(0x0231).name, decode_state(0x0237).name
('SWITCH_ON_DISABLED', 'READY_TO_SWITCH_ON', 'OPERATION_ENABLED')
>>> decode_state(0x0208).name, decode_state(0x0217).name
('FAULT', 'QUICK_STOP_ACTIVE')

The controlword that moves a drive one step toward operation enabled:

>>> hex(step_toward(PowerState.SWITCH_ON_DISABLED, PowerState.OPERATION_ENABLED))
'0x6'
>>> hex(step_toward(PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED))
'0xf'

RPDO1 (controlword, target position, mode) round trip:

>>> payload = pack_rpdo1(CONTROLWORD_ENABLE_OPERATION, -1234, MODE_CSP)
>>> payload.hex(), unpack_rpdo1(payload)
('0f002efbffff08', (15, -1234, 8))

Interpolated position mode (7): the same RPDO1 frame, but its 32-bit field is
mapped to the interpolation data record 0x60C1:01 instead of 0x607A, and the
controlword carries bit 4 "enable ip mode" once the drive is enabled:

>>> operation_mode("ip"), [hex(entry) for entry in rpdo1_mapping(MODE_IP)]
(7, ['0x60400010', '0x60c10120', '0x60600008'])
>>> hex(operation_controlword(CONTROLWORD_ENABLE_OPERATION, MODE_IP)), ip_mode_active(0x1237)
('0x1f', True)

Units: encoder counts of the motor times the gear ratio per joint radian:

>>> scale = JointScale(counts_per_rev=8192, gear_ratio=100.0)
>>> scale.rad_to_counts(math.pi / 2)
204800
>>> round(scale.counts_to_rad(204800), 6) == round(math.pi / 2, 6)
True
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum

# --- object dictionary indexes (CiA 301 communication, CiA 402 device profile)
DEVICE_TYPE = 0x1000  # UNSIGNED32, 0x00020192 = CiA 402 servo drive
ERROR_REGISTER = 0x1001
CONSUMER_HEARTBEAT_TIME = 0x1016  # sub 1: (node-id << 16) | time_ms
PRODUCER_HEARTBEAT_TIME = 0x1017  # UNSIGNED16, ms
RPDO1_COMMUNICATION = 0x1400
RPDO1_MAPPING = 0x1600
TPDO1_COMMUNICATION = 0x1800
TPDO2_COMMUNICATION = 0x1801
TPDO1_MAPPING = 0x1A00
TPDO2_MAPPING = 0x1A01
BRAKE_ENGAGED = 0x2001  # manufacturer: UNSIGNED8, 1 = holding brake engaged
ERROR_CODE = 0x603F  # UNSIGNED16, last fault (CiA 402 / EMCY code)
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
QUICK_STOP_OPTION_CODE = 0x605A
MODES_OF_OPERATION = 0x6060  # INTEGER8
MODES_OF_OPERATION_DISPLAY = 0x6061
POSITION_ACTUAL_VALUE = 0x6064  # INTEGER32, counts
FOLLOWING_ERROR_WINDOW = 0x6065  # UNSIGNED32, counts
VELOCITY_ACTUAL_VALUE = 0x606C  # INTEGER32, counts/s
TARGET_POSITION = 0x607A  # INTEGER32, counts
HOME_OFFSET = 0x607C  # INTEGER32, counts
HOMING_METHOD = 0x6098  # INTEGER8
HOMING_SPEEDS = 0x6099  # sub 1: speed during search for switch, counts/s
# Interpolated position mode (CiA 402-2, objects 0x60C0-0x60C4)
INTERPOLATION_SUB_MODE_SELECT = 0x60C0  # INTEGER16: 0 = linear interpolation; < 0 manufacturer specific
INTERPOLATION_DATA_RECORD = 0x60C1  # sub 1: the position set-point, INTEGER32 counts (linear interpolation)
INTERPOLATION_TIME_PERIOD = 0x60C2  # sub 1: value, sub 2: index (10^index s)
DIGITAL_OUTPUTS = 0x60FE  # sub 1: physical outputs, bit 0 = set brake

DEVICE_TYPE_SERVO = 0x00020192

# --- modes of operation (0x6060)
MODE_PROFILE_POSITION = 1
MODE_HOMING = 6
MODE_IP = 7  # interpolated position
MODE_CSP = 8  # cyclic synchronous position
# The streaming modes a joint may be configured for (DriveJointConfig.operation_mode).
OPERATION_MODES = {"csp": MODE_CSP, "ip": MODE_IP}

# Sub-modes of interpolated position mode (0x60C0) the drives implement.
IP_SUB_MODE_LINEAR = 0

# Homing methods (0x6098) the simulated drives implement.
HOMING_ON_SWITCH = 19  # positive home switch, falling edge: search, then set home offset
HOMING_ON_CURRENT_POSITION = 37  # CiA 402-2 method 37 (35 in older editions)

# --- controlword commands (CiA 402 "device control commands")
CONTROLWORD_DISABLE_VOLTAGE = 0x0000
CONTROLWORD_QUICK_STOP = 0x0002
CONTROLWORD_SHUTDOWN = 0x0006
CONTROLWORD_SWITCH_ON = 0x0007  # also "disable operation"
CONTROLWORD_ENABLE_OPERATION = 0x000F
CONTROLWORD_FAULT_RESET = 0x0080  # acts on the rising edge of bit 7
CONTROLWORD_HOMING_START = 0x0010  # bit 4 in homing mode: start homing
CONTROLWORD_ENABLE_IP_MODE = 0x0010  # bit 4 in interpolated position mode: enable ip mode

# --- statusword bits
STATUS_VOLTAGE_ENABLED = 1 << 4
STATUS_REMOTE = 1 << 9
STATUS_TARGET_REACHED = 1 << 10
STATUS_HOMING_ATTAINED = 1 << 12  # in homing mode
STATUS_IP_MODE_ACTIVE = 1 << 12  # in interpolated position mode: the drive follows the data record
STATUS_HOMING_ERROR = 1 << 13  # in homing mode (following error in CSP)
STATUS_STO_ACTIVE = 1 << 14  # manufacturer: E-stop chain open, safe torque off
STATUS_POSITION_VALID = 1 << 15  # manufacturer: homed since power-up, position valid

# --- error codes (0x603F and EMCY, CiA 301/402)
ERROR_NONE = 0x0000
ERROR_HEARTBEAT = 0x8130  # life guard / heartbeat error (master heartbeat lost)
ERROR_FOLLOWING = 0x8611  # following error too large
ERROR_POSITION_LIMIT = 0x8612  # reference limit: position outside the joint range
ERROR_STO = 0x5441  # manufacturer use in this cell: STO request while enabled
ERROR_MESSAGES = {
    ERROR_NONE: "no error",
    ERROR_HEARTBEAT: "heartbeat error (master heartbeat lost)",
    ERROR_FOLLOWING: "following error too large",
    ERROR_POSITION_LIMIT: "position limit exceeded",
    ERROR_STO: "safe torque off (E-stop chain opened while enabled)",
    # CiA 402 / CiA 301 error code classes a drive commonly reports (0x603F, EMCY).
    0x2310: "continuous over-current (motor or cable)",
    0x3210: "DC link over-voltage",
    0x3220: "DC link under-voltage",
    0x4310: "drive over-temperature",
    0x7305: "incremental encoder 1 broken",
}

# --- COB-IDs (CiA 301 predefined connection set)
COB_NMT = 0x000
COB_SYNC = 0x080
COB_EMCY = 0x080  # + node
COB_TPDO1 = 0x180  # + node
COB_RPDO1 = 0x200  # + node
COB_TPDO2 = 0x280  # + node
COB_SDO_TX = 0x580  # + node: server -> client
COB_SDO_RX = 0x600  # + node: client -> server
COB_HEARTBEAT = 0x700  # + node

NMT_START = 0x01
NMT_STOP = 0x02
NMT_PRE_OPERATIONAL = 0x80
NMT_RESET_NODE = 0x81
NMT_RESET_COMMUNICATION = 0x82
# Heartbeat state bytes
HEARTBEAT_BOOTUP = 0x00
HEARTBEAT_STOPPED = 0x04
HEARTBEAT_OPERATIONAL = 0x05
HEARTBEAT_PRE_OPERATIONAL = 0x7F


class PowerState(IntEnum):
    """CiA 402 power state machine states."""

    NOT_READY_TO_SWITCH_ON = 0
    SWITCH_ON_DISABLED = 1
    READY_TO_SWITCH_ON = 2
    SWITCHED_ON = 3
    OPERATION_ENABLED = 4
    QUICK_STOP_ACTIVE = 5
    FAULT_REACTION_ACTIVE = 6
    FAULT = 7


# (mask, value, state): CiA 402 statusword state coding, checked in order.
_STATE_CODING = (
    (0x4F, 0x00, PowerState.NOT_READY_TO_SWITCH_ON),
    (0x4F, 0x40, PowerState.SWITCH_ON_DISABLED),
    (0x6F, 0x21, PowerState.READY_TO_SWITCH_ON),
    (0x6F, 0x23, PowerState.SWITCHED_ON),
    (0x6F, 0x27, PowerState.OPERATION_ENABLED),
    (0x6F, 0x07, PowerState.QUICK_STOP_ACTIVE),
    (0x4F, 0x0F, PowerState.FAULT_REACTION_ACTIVE),
    (0x4F, 0x08, PowerState.FAULT),
)
_STATE_BITS = {state: value for _, value, state in _STATE_CODING}

# States in which a drive applies no commanded motion: quick stop active (its
# own ramp, 0x605A), switch on disabled (no torque), fault reaction and fault.
# A quick stop counts as carried out once the drive's statusword shows one.
STOPPED_STATES = frozenset({
    PowerState.QUICK_STOP_ACTIVE, PowerState.SWITCH_ON_DISABLED, PowerState.FAULT_REACTION_ACTIVE, PowerState.FAULT,
})


def decode_state(statusword: int) -> PowerState:
    """Power state coded in bits 0-3, 5 and 6 of the statusword (0x6041).

    >>> decode_state(0x0000).name
    'NOT_READY_TO_SWITCH_ON'
    """
    for mask, value, state in _STATE_CODING:
        if statusword & mask == value:
            return state
    # Every 7-bit pattern not listed is "not ready to switch on" (bit 0 clear).
    return PowerState.NOT_READY_TO_SWITCH_ON


def encode_state(state: PowerState) -> int:
    """Statusword bits 0-6 for ``state`` (drive side).

    >>> hex(encode_state(PowerState.OPERATION_ENABLED))
    '0x37'
    """
    bits = _STATE_BITS[state]
    if state in (PowerState.SWITCHED_ON, PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE):
        bits |= STATUS_VOLTAGE_ENABLED
    return bits


def command_of(controlword: int) -> str:
    """The device control command in ``controlword`` (bits 0-3 and 7).

    >>> command_of(0x0F), command_of(0x06), command_of(0x02), command_of(0x80)
    ('enable_operation', 'shutdown', 'quick_stop', 'fault_reset')
    """
    if controlword & 0x80:
        return "fault_reset"
    if not controlword & 0x02:
        return "disable_voltage"
    if not controlword & 0x04:
        return "quick_stop"
    low = controlword & 0x0F
    if low & 0x07 == 0x06 and not low & 0x01:
        return "shutdown"
    if low == 0x07:
        return "switch_on"
    if low == 0x0F:
        return "enable_operation"
    return "shutdown"


def apply_command(state: PowerState, command: str, *, enable_allowed: bool = True) -> PowerState:
    """Drive-side transition of the power state machine for one command.

    ``enable_allowed`` False (STO active) keeps the drive in switch on disabled.

    >>> apply_command(PowerState.SWITCH_ON_DISABLED, "shutdown").name
    'READY_TO_SWITCH_ON'
    >>> apply_command(PowerState.OPERATION_ENABLED, "quick_stop").name
    'QUICK_STOP_ACTIVE'
    >>> apply_command(PowerState.SWITCH_ON_DISABLED, "shutdown", enable_allowed=False).name
    'SWITCH_ON_DISABLED'
    """
    S = PowerState
    if state in (S.FAULT, S.FAULT_REACTION_ACTIVE, S.NOT_READY_TO_SWITCH_ON):
        return state  # fault reset is an edge, handled by the drive (transition 15)
    if command == "disable_voltage":
        return S.SWITCH_ON_DISABLED  # transitions 7, 9, 10, 12
    if command == "quick_stop":
        if state == S.OPERATION_ENABLED:
            return S.QUICK_STOP_ACTIVE  # transition 11
        if state == S.QUICK_STOP_ACTIVE:
            return state
        return S.SWITCH_ON_DISABLED  # transitions 7, 10
    if state == S.QUICK_STOP_ACTIVE:
        return state  # leaves only by disable voltage or the end of the ramp
    if not enable_allowed:
        return S.SWITCH_ON_DISABLED
    if command == "shutdown":
        return S.READY_TO_SWITCH_ON  # transitions 2, 6, 8
    if command == "switch_on":
        if state in (S.READY_TO_SWITCH_ON, S.SWITCHED_ON, S.OPERATION_ENABLED):
            return S.SWITCHED_ON  # transitions 3, 5
        return state
    if command == "enable_operation":
        if state == S.SWITCHED_ON or state == S.OPERATION_ENABLED:
            return S.OPERATION_ENABLED  # transition 4
        if state == S.READY_TO_SWITCH_ON:
            return S.SWITCHED_ON  # 3 first; 4 on the next frame
        return state
    return state


def step_toward(state: PowerState, target: PowerState) -> int:
    """Controlword that moves a drive in ``state`` one step toward ``target``.

    ``target`` is OPERATION_ENABLED, SWITCH_ON_DISABLED (disable) or
    QUICK_STOP_ACTIVE.  A faulted drive gets the disable voltage command:
    leaving FAULT needs an explicit fault reset.

    >>> hex(step_toward(PowerState.READY_TO_SWITCH_ON, PowerState.OPERATION_ENABLED))
    '0x7'
    >>> hex(step_toward(PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE))
    '0x2'
    """
    S = PowerState
    if target == S.QUICK_STOP_ACTIVE:
        return CONTROLWORD_QUICK_STOP
    if target == S.SWITCH_ON_DISABLED or state in (S.FAULT, S.FAULT_REACTION_ACTIVE, S.QUICK_STOP_ACTIVE):
        return CONTROLWORD_DISABLE_VOLTAGE
    if state in (S.SWITCH_ON_DISABLED, S.NOT_READY_TO_SWITCH_ON):
        return CONTROLWORD_SHUTDOWN
    if state == S.READY_TO_SWITCH_ON:
        return CONTROLWORD_SWITCH_ON
    return CONTROLWORD_ENABLE_OPERATION


# --- PDO layouts.  Little-endian (CiA 301); sizes in bits for the mapping entries.
RPDO1_LAYOUT = ((CONTROLWORD, 0, 16), (TARGET_POSITION, 0, 32), (MODES_OF_OPERATION, 0, 8))
# IP mode: the set-point goes to the interpolation data record (same size and place in the frame).
RPDO1_LAYOUT_IP = ((CONTROLWORD, 0, 16), (INTERPOLATION_DATA_RECORD, 1, 32), (MODES_OF_OPERATION, 0, 8))
TPDO1_LAYOUT = ((STATUSWORD, 0, 16), (POSITION_ACTUAL_VALUE, 0, 32), (MODES_OF_OPERATION_DISPLAY, 0, 8))
TPDO2_LAYOUT = ((VELOCITY_ACTUAL_VALUE, 0, 32), (ERROR_CODE, 0, 16), (BRAKE_ENGAGED, 0, 8))
_RPDO1 = struct.Struct("<Hib")
_TPDO1 = struct.Struct("<Hib")
_TPDO2 = struct.Struct("<iHB")
RPDO1_SIZE = _RPDO1.size
TPDO1_SIZE = _TPDO1.size
TPDO2_SIZE = _TPDO2.size


def mapping_entry(index: int, subindex: int, bits: int) -> int:
    """PDO mapping entry (CiA 301 7.4.8): index << 16 | subindex << 8 | length.

    >>> hex(mapping_entry(0x6041, 0, 16))
    '0x60410010'
    """
    return (index << 16) | (subindex << 8) | bits


def operation_mode(name: str) -> int:
    """Modes of operation (0x6060) of a configured streaming mode ("csp" or "ip").

    >>> operation_mode("csp")
    8
    """
    return OPERATION_MODES[name]


def rpdo1_layout(mode: int) -> tuple:
    """The RPDO1 layout of a joint streaming in ``mode`` (MODE_CSP or MODE_IP)."""
    return RPDO1_LAYOUT_IP if mode == MODE_IP else RPDO1_LAYOUT


def rpdo1_mapping(mode: int) -> list[int]:
    """The RPDO1 mapping entries (0x1600:01..03) for ``mode``.

    >>> [hex(entry) for entry in rpdo1_mapping(MODE_CSP)]
    ['0x60400010', '0x607a0020', '0x60600008']
    """
    return [mapping_entry(*entry) for entry in rpdo1_layout(mode)]


def operation_controlword(controlword: int, mode: int) -> int:
    """``controlword`` with bit 4 "enable ip mode" in interpolated position
    mode, for a drive that is operation enabled (the command is enable operation).

    >>> hex(operation_controlword(CONTROLWORD_ENABLE_OPERATION, MODE_CSP))
    '0xf'
    >>> hex(operation_controlword(CONTROLWORD_SHUTDOWN, MODE_IP))
    '0x6'
    """
    if mode == MODE_IP and controlword == CONTROLWORD_ENABLE_OPERATION:
        return controlword | CONTROLWORD_ENABLE_IP_MODE
    return controlword


def ip_mode_active(statusword: int) -> bool:
    """Statusword bit 12 in interpolated position mode: "ip mode active".

    >>> ip_mode_active(0x0237)
    False
    """
    return bool(statusword & STATUS_IP_MODE_ACTIVE)


def pack_rpdo1(controlword: int, target_counts: int, mode: int) -> bytes:
    return _RPDO1.pack(controlword & 0xFFFF, target_counts, mode)


def unpack_rpdo1(data: bytes) -> tuple[int, int, int]:
    """(controlword, target position counts, mode); ProtocolError-worthy input raises ValueError."""
    if len(data) != _RPDO1.size:
        raise ValueError(f"RPDO1 needs {_RPDO1.size} bytes, got {len(data)}")
    return _RPDO1.unpack(data)


def pack_tpdo1_into(buffer: bytearray, statusword: int, position_counts: int, mode: int) -> None:
    """Fill a reused 7-byte buffer (the simulated drives avoid allocations)."""
    _TPDO1.pack_into(buffer, 0, statusword & 0xFFFF, position_counts, mode)


def unpack_tpdo1(data: bytes) -> tuple[int, int, int]:
    """(statusword, actual position counts, mode display).

    >>> unpack_tpdo1(bytes.fromhex("3782e8030000" "08"))
    (33335, 1000, 8)
    """
    if len(data) != _TPDO1.size:
        raise ValueError(f"TPDO1 needs {_TPDO1.size} bytes, got {len(data)}")
    return _TPDO1.unpack(data)


def pack_tpdo2_into(buffer: bytearray, velocity_counts_s: int, error_code: int, brake_engaged: bool) -> None:
    _TPDO2.pack_into(buffer, 0, velocity_counts_s, error_code & 0xFFFF, 1 if brake_engaged else 0)


def unpack_tpdo2(data: bytes) -> tuple[int, int, bool]:
    """(actual velocity counts/s, error code 0x603F, brake engaged).

    >>> unpack_tpdo2(bytes.fromhex("f4ffffff" "1186" "01"))
    (-12, 34321, True)
    """
    if len(data) != _TPDO2.size:
        raise ValueError(f"TPDO2 needs {_TPDO2.size} bytes, got {len(data)}")
    velocity, code, brake = _TPDO2.unpack(data)
    return velocity, code, bool(brake)


def heartbeat_consumer_entry(node_id: int, time_ms: int) -> int:
    """0x1016 sub-entry: node-id in bits 16-23, time in ms in bits 0-15.

    >>> hex(heartbeat_consumer_entry(0x7F, 300))
    '0x7f012c'
    """
    return ((node_id & 0xFF) << 16) | (time_ms & 0xFFFF)


# --- SDO expedited transfer (CiA 301 7.2.4.3)
SDO_ABORT = 0x80


def sdo_upload_request(index: int, subindex: int) -> bytes:
    """Initiate upload request (ccs = 2).

    >>> sdo_upload_request(0x6041, 0).hex()
    '4041600000000000'
    """
    return struct.pack("<BHB4x", 0x40, index, subindex)


def sdo_expedited_upload_response(index: int, subindex: int, value: bytes) -> bytes:
    """Initiate upload response, expedited, size indicated (scs = 2).

    >>> sdo_expedited_upload_response(0x6041, 0, b"\\x37\\x02").hex()
    '4b41600037020000'
    """
    n = len(value)
    if not 1 <= n <= 4:
        raise ValueError(f"expedited transfer carries 1-4 bytes, got {n}")
    command = 0x43 | ((4 - n) << 2)
    return struct.pack("<BHB", command, index, subindex) + value + bytes(4 - n)


def sdo_expedited_download_request(index: int, subindex: int, value: bytes) -> bytes:
    """Initiate download request, expedited, size indicated (ccs = 1).

    >>> sdo_expedited_download_request(0x1017, 0, (100).to_bytes(2, "little")).hex()
    '2b17100064000000'
    """
    n = len(value)
    if not 1 <= n <= 4:
        raise ValueError(f"expedited transfer carries 1-4 bytes, got {n}")
    command = 0x23 | ((4 - n) << 2)
    return struct.pack("<BHB", command, index, subindex) + value + bytes(4 - n)


def sdo_download_response(index: int, subindex: int) -> bytes:
    return struct.pack("<BHB4x", 0x60, index, subindex)


def sdo_abort(index: int, subindex: int, code: int) -> bytes:
    """Abort SDO transfer (cs = 4), e.g. 0x06020000 object does not exist.

    >>> sdo_abort(0x2FFF, 0, 0x06020000).hex()
    '80ff2f0000000206'
    """
    return struct.pack("<BHBI", SDO_ABORT, index, subindex, code)


def parse_sdo_upload_response(data: bytes, index: int, subindex: int) -> bytes:
    """Value of an expedited upload response for ``index``/``subindex``.

    >>> parse_sdo_upload_response(bytes.fromhex("4b41600037020000"), 0x6041, 0).hex()
    '3702'
    >>> parse_sdo_upload_response(bytes.fromhex("8041600000000206"), 0x6041, 0)
    Traceback (most recent call last):
    ...
    ValueError: SDO abort 0x06020000 for 0x6041:00
    """
    if len(data) != 8:
        raise ValueError(f"SDO frame needs 8 bytes, got {len(data)}")
    command, got_index, got_sub = struct.unpack_from("<BHB", data)
    if (got_index, got_sub) != (index, subindex):
        raise ValueError(f"SDO reply for 0x{got_index:04X}:{got_sub:02X}, expected 0x{index:04X}:{subindex:02X}")
    if command == SDO_ABORT:
        code = struct.unpack_from("<I", data, 4)[0]
        raise ValueError(f"SDO abort 0x{code:08X} for 0x{index:04X}:{subindex:02X}")
    if command & 0xE3 != 0x43:
        raise ValueError(f"not an expedited upload response with size: command 0x{command:02X}")
    size = 4 - ((command >> 2) & 0x03)
    return bytes(data[4 : 4 + size])


# --- units: the ONE place where radians become drive counts.
@dataclass(frozen=True)
class JointScale:
    """Counts of the motor encoder per motor revolution times the gear ratio.

    joint radians × counts_per_rev × gear_ratio / 2π = drive counts (0x607A,
    0x6064); velocities (0x606C) use the same factor per second.
    """

    counts_per_rev: int
    gear_ratio: float

    @property
    def counts_per_rad(self) -> float:
        return self.counts_per_rev * self.gear_ratio / (2.0 * math.pi)

    def rad_to_counts(self, rad: float) -> int:
        """Nearest count; outside INTEGER32 raises ValueError.

        >>> JointScale(8192, 100.0).rad_to_counts(1e9)
        Traceback (most recent call last):
        ...
        ValueError: 1e+09 rad is outside the drive's INTEGER32 position range
        """
        counts = round(rad * self.counts_per_rad)
        if not -(2**31) <= counts < 2**31:
            raise ValueError(f"{rad:g} rad is outside the drive's INTEGER32 position range")
        return counts

    def counts_to_rad(self, counts: int) -> float:
        return counts / self.counts_per_rad
