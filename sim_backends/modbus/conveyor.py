"""The simulated conveyor drive: the register map of ``docs/protocols.md`` over ``plant.belt``.

Holding registers are the drive's parameters (control word, speed setpoint,
acceleration) and read back what was written; input registers and discrete
inputs are computed from the belt at each request.  An address outside the
map is exception 2 (ILLEGAL DATA ADDRESS), a setpoint above the drive's
maximum is exception 3 (ILLEGAL DATA VALUE), as a real VFD answers.

Holding register comm_timeout (10 ms per count, 0 = off, the factory
default) is the drive's communication-loss watchdog, run by ``plant.belt`` in
plant time: every request whose answer goes out intact restarts it
(:meth:`answered`; a ``modbus_drop``/``modbus_garbage``/``modbus_disconnect``
answer does not), and when it expires while the belt runs the belt ramps to a
stop and latches fault 0x7520 (communication loss).

Holding register stop_at_eye arms the drive's stop on a photo-eye's rising
edge (n = the eye at discrete input n - 1, 0 = off; it reads back 0 once the
drive has stopped); input registers edge_counts + a count the rising edges of
the eye at discrete input a (``Belt.edge_counts``, counted in the plant step).
"""

from __future__ import annotations

from pymodbus.constants import ExcCodes

from drivers.conveyor import codec
from drivers.conveyor.config import ConveyorRegisterMap
from sim_backends.modbus.server import PlantDatastore


class ConveyorDatastore(PlantDatastore):
    target = "conveyor"

    def __init__(self, plant, register_map: ConveyorRegisterMap, device_id: int, *, accept_any_id: bool) -> None:
        super().__init__(plant, device_id, accept_any_id=accept_any_id)
        if getattr(plant, "belt", None) is None:
            raise ValueError("the plant has no 'belt' component: plant.add('belt', Belt()) first")
        self.map = register_map
        m = register_map
        belt = plant.belt
        self.holding = {
            m.control_word: 0,
            m.speed_setpoint: int(round(belt.speed_setpoint_mm_s)),
            m.acceleration: int(round(belt.acceleration_mm_s2)),
            m.comm_timeout: codec.comm_timeout_to_counts(belt.comm_timeout_s or None),
        }
        if m.stop_at_eye is not None:
            self.holding[m.stop_at_eye] = 0
        self.eye_addresses = {address: name for name, address in m.photo_eyes.items()}

    def _input_registers(self) -> dict[int, int]:
        m, belt = self.map, self.plant.belt
        b = m.status_bits
        status = (
            (int(belt.running) << b.running)
            | (int(belt.at_speed) << b.at_speed)
            | (int(belt.fault) << b.fault)
            | (int(belt.remote_enabled) << b.remote_enabled)
        )
        counts = codec.position_to_counts(belt.position_mm, m.position_mm_per_count)
        first, second = codec.split_uint32(counts, m.position_high_word_first)
        speed = max(-0x8000, min(0x7FFF, round(belt.speed_mm_s)))
        registers = {
            m.status_word: status,
            m.actual_speed: codec.from_int16(speed),
            m.position: first,
            m.position + 1: second,
            m.fault_code: belt.fault_code & 0xFFFF,
        }
        if m.edge_counts is not None:
            for address, name in self.eye_addresses.items():
                registers[m.edge_counts + address] = belt.edge_counts.get(name, 0) & 0xFFFF
        return registers

    def read(self, table: str, address: int, count: int):
        if table == "holding":
            source = self.holding
            if self.map.stop_at_eye is not None:  # the drive disarms it when it stops at the eye
                armed = self.plant.belt.stop_at_eye
                source[self.map.stop_at_eye] = 0 if armed is None else self._eye_value(armed)
        elif table == "input":
            source = self._input_registers()
        elif table == "discrete_inputs":
            eyes = self.plant.belt.eyes
            source = {a: bool(eyes.get(name, False)) for a, name in self.eye_addresses.items()}
        else:
            return ExcCodes.ILLEGAL_ADDRESS  # the drive has no coils
        values = []
        for a in range(address, address + count):
            if a not in source:
                return ExcCodes.ILLEGAL_ADDRESS
            values.append(source[a])
        return values

    def write(self, table: str, address: int, values: list):
        if table != "holding":
            return ExcCodes.ILLEGAL_ADDRESS
        m, belt = self.map, self.plant.belt
        updates = dict(zip(range(address, address + len(values)), (int(v) for v in values)))
        if any(a not in self.holding for a in updates):
            return ExcCodes.ILLEGAL_ADDRESS
        if m.speed_setpoint in updates and updates[m.speed_setpoint] > belt.max_speed_mm_s:
            return ExcCodes.ILLEGAL_VALUE
        if m.stop_at_eye is not None and m.stop_at_eye in updates:
            value = updates[m.stop_at_eye]
            if value and (value - 1) not in self.eye_addresses:
                return ExcCodes.ILLEGAL_VALUE  # no photo-eye at that discrete input
            belt.stop_at_eye = self.eye_addresses[value - 1] if value else None
        self.holding.update(updates)
        if m.speed_setpoint in updates:
            belt.command(speed_setpoint_mm_s=updates[m.speed_setpoint])
        if m.acceleration in updates:
            belt.command(acceleration_mm_s2=max(1, updates[m.acceleration]))
        now_s = self.plant.time_s
        if m.comm_timeout in updates:
            belt.command(comm_timeout_s=codec.comm_timeout_from_counts(updates[m.comm_timeout]) or 0.0, now_s=now_s)
        if m.control_word in updates:
            word, bits = updates[m.control_word], m.control_bits
            belt.command(
                run=codec.bit(word, bits.run),
                reverse=codec.bit(word, bits.reverse),
                fault_reset=codec.bit(word, bits.fault_reset),
                now_s=now_s,
            )
        return None

    def _eye_value(self, name: str) -> int:
        return next(address + 1 for address, eye in self.eye_addresses.items() if eye == name)

    def answered(self) -> None:
        # Outside plant.lock (the server's packet hook): one float store, in plant time.
        self.plant.belt.communication(self.plant.time_s)
