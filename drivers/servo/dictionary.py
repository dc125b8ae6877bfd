"""The object dictionary the PA-10 joint drives expose (built in code, no EDS file).

One table serves the master (a canopen ``ObjectDictionary`` for each
RemoteNode, so SDO values decode by name and type) and the simulated drives
(their initial values).  Data types as CiA 301 names them.

>>> entry = OBJECTS[(0x6041, 0)]
>>> entry.name, entry.data_type, entry.access
('statusword', 'u16', 'ro')
>>> encode_value(0x6064, 0, -5).hex()
'fbffffff'
>>> decode_value(0x6064, 0, bytes.fromhex("fbffffff"))
-5
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from drivers.servo import cia402 as c

_FORMATS = {"u8": "<B", "i8": "<b", "u16": "<H", "i16": "<h", "u32": "<I", "i32": "<i"}
# canopen.objectdictionary.datatypes codes (CiA 301 table 44)
_CANOPEN_TYPES = {"u8": 0x5, "i8": 0x2, "u16": 0x6, "i16": 0x3, "u32": 0x7, "i32": 0x4}


@dataclass(frozen=True)
class ObjectEntry:
    index: int
    subindex: int
    name: str
    data_type: str  # u8 i8 u16 i16 u32 i32
    access: str  # ro, rw
    default: int = 0

    @property
    def size(self) -> int:
        return struct.calcsize(_FORMATS[self.data_type])


def _pdo_entries(communication: int, mapping: int, cob_id: int, transmission_type: int, layout) -> list[ObjectEntry]:
    entries = [
        ObjectEntry(communication, 1, "cob_id", "u32", "rw", cob_id),
        ObjectEntry(communication, 2, "transmission_type", "u8", "rw", transmission_type),
        ObjectEntry(communication, 3, "inhibit_time", "u16", "rw", 0),
        ObjectEntry(communication, 5, "event_timer", "u16", "rw", 0),
        ObjectEntry(mapping, 0, "number_of_entries", "u8", "rw", len(layout)),
    ]
    for i, (index, subindex, bits) in enumerate(layout, start=1):
        entries.append(ObjectEntry(mapping, i, f"mapping_{i}", "u32", "rw", c.mapping_entry(index, subindex, bits)))
    for i in range(len(layout) + 1, 9):
        entries.append(ObjectEntry(mapping, i, f"mapping_{i}", "u32", "rw", 0))
    return entries


def _table() -> dict[tuple[int, int], ObjectEntry]:
    entries = [
        ObjectEntry(c.DEVICE_TYPE, 0, "device_type", "u32", "ro", c.DEVICE_TYPE_SERVO),
        ObjectEntry(c.ERROR_REGISTER, 0, "error_register", "u8", "ro"),
        ObjectEntry(c.CONSUMER_HEARTBEAT_TIME, 0, "consumer_heartbeat_count", "u8", "ro", 1),
        ObjectEntry(c.CONSUMER_HEARTBEAT_TIME, 1, "consumer_heartbeat_time_1", "u32", "rw", 0),
        ObjectEntry(c.PRODUCER_HEARTBEAT_TIME, 0, "producer_heartbeat_time", "u16", "rw", 0),
        *_pdo_entries(c.RPDO1_COMMUNICATION, c.RPDO1_MAPPING, c.COB_RPDO1, 255, c.RPDO1_LAYOUT),
        *_pdo_entries(c.TPDO1_COMMUNICATION, c.TPDO1_MAPPING, c.COB_TPDO1, 1, c.TPDO1_LAYOUT),
        *_pdo_entries(c.TPDO2_COMMUNICATION, c.TPDO2_MAPPING, c.COB_TPDO2, 1, c.TPDO2_LAYOUT),
        ObjectEntry(c.BRAKE_ENGAGED, 0, "brake_engaged", "u8", "ro", 1),
        ObjectEntry(c.ERROR_CODE, 0, "error_code", "u16", "ro"),
        ObjectEntry(c.CONTROLWORD, 0, "controlword", "u16", "rw"),
        ObjectEntry(c.STATUSWORD, 0, "statusword", "u16", "ro"),
        ObjectEntry(c.QUICK_STOP_OPTION_CODE, 0, "quick_stop_option_code", "i16", "rw", 2),
        ObjectEntry(c.MODES_OF_OPERATION, 0, "modes_of_operation", "i8", "rw", c.MODE_CSP),
        ObjectEntry(c.MODES_OF_OPERATION_DISPLAY, 0, "modes_of_operation_display", "i8", "ro", c.MODE_CSP),
        ObjectEntry(c.POSITION_ACTUAL_VALUE, 0, "position_actual_value", "i32", "ro"),
        ObjectEntry(c.FOLLOWING_ERROR_WINDOW, 0, "following_error_window", "u32", "rw", 10000),
        ObjectEntry(c.VELOCITY_ACTUAL_VALUE, 0, "velocity_actual_value", "i32", "ro"),
        ObjectEntry(c.TARGET_POSITION, 0, "target_position", "i32", "rw"),
        ObjectEntry(c.HOME_OFFSET, 0, "home_offset", "i32", "rw"),
        ObjectEntry(c.HOMING_METHOD, 0, "homing_method", "i8", "rw", c.HOMING_ON_CURRENT_POSITION),
        ObjectEntry(c.HOMING_SPEEDS, 1, "speed_during_search_for_switch", "u32", "rw", 10000),
        ObjectEntry(c.INTERPOLATION_SUB_MODE_SELECT, 0, "interpolation_sub_mode_select", "i16", "rw",
                    c.IP_SUB_MODE_LINEAR),
        ObjectEntry(c.INTERPOLATION_DATA_RECORD, 0, "interpolation_data_record_count", "u8", "ro", 1),
        ObjectEntry(c.INTERPOLATION_DATA_RECORD, 1, "interpolation_data_record_1", "i32", "rw"),
        ObjectEntry(c.INTERPOLATION_TIME_PERIOD, 1, "interpolation_time_period_value", "u8", "rw", 4),
        ObjectEntry(c.INTERPOLATION_TIME_PERIOD, 2, "interpolation_time_index", "i8", "rw", -3),
        ObjectEntry(c.DIGITAL_OUTPUTS, 1, "physical_outputs", "u32", "ro", 1),
    ]
    return {(e.index, e.subindex): e for e in entries}


OBJECTS: dict[tuple[int, int], ObjectEntry] = _table()


def encode_value(index: int, subindex: int, value: int) -> bytes:
    return struct.pack(_FORMATS[OBJECTS[(index, subindex)].data_type], value)


def decode_value(index: int, subindex: int, data: bytes) -> int:
    entry = OBJECTS[(index, subindex)]
    if len(data) != entry.size:
        raise ValueError(f"0x{index:04X}:{subindex:02X} needs {entry.size} bytes, got {len(data)}")
    return struct.unpack(_FORMATS[entry.data_type], data)[0]


def build_object_dictionary():
    """The table as a ``canopen.ObjectDictionary`` (for RemoteNode)."""
    from canopen.objectdictionary import ObjectDictionary, ODRecord, ODVariable

    od = ObjectDictionary()
    by_index: dict[int, list[ObjectEntry]] = {}
    for entry in OBJECTS.values():
        by_index.setdefault(entry.index, []).append(entry)
    for index, entries in sorted(by_index.items()):
        if len(entries) == 1 and entries[0].subindex == 0:
            od.add_object(_variable(ODVariable, entries[0]))
            continue
        record = ODRecord(f"object_{index:04X}", index)
        for entry in entries:
            record.add_member(_variable(ODVariable, entry))
        od.add_object(record)
    return od


def _variable(cls, entry: ObjectEntry):
    variable = cls(entry.name, entry.index, entry.subindex)
    variable.data_type = _CANOPEN_TYPES[entry.data_type]
    variable.access_type = entry.access
    variable.default = entry.default
    return variable
