"""Modbus backend of :class:`~drivers.conveyor.base.ConveyorDriver` (TCP or RTU).

>>> from drivers.conveyor.config import ConveyorConfig
>>> c = ModbusConveyor(ConveyorConfig(backend="modbus-rtu", url="rtu:///dev/null-no-such-port"))
>>> c.status()
Traceback (most recent call last):
...
drivers.errors.NotConnectedError: conveyor: read input registers 0..4: cannot connect to rtu:///dev/null-no-such-port (device off, unplugged or refusing)
>>> c.close()
"""

from __future__ import annotations

import threading

from drivers.errors import DriverError
from drivers.conveyor import codec
from drivers.conveyor.base import ConveyorDriver
from drivers.conveyor.config import ConveyorConfig
from drivers.modbus_transport import ModbusTransport


class ModbusConveyor(ConveyorDriver):
    """The drive behind ``config.url``; the link opens on first use and reopens after a loss.

    On every new link (the first, and after each reconnect: the drive may have
    been power-cycled back to its factory default, watchdog off) comm_timeout
    is written again right after the link's first answer, best effort; every
    run command writes it too (and fails if it cannot).
    """

    def __init__(self, config: ConveyorConfig, *, name: str = "conveyor") -> None:
        super().__init__(config, name=name)
        self.transport = ModbusTransport(
            config.url, device_id=config.device_id, timeout_s=config.timeout_s,
            retries=config.retries, name=name,
        )
        m = config.register_map
        self._input_first, self._input_count = m.input_block()
        eyes = m.photo_eyes.values()
        self._eye_first, self._eye_count = min(eyes), max(eyes) - min(eyes) + 1
        self._edge_block = m.edge_count_block()
        self._configured_link = 0  # transport.links_opened when comm_timeout was last written
        self._configure_lock = threading.Lock()

    def _close_link(self) -> None:
        self.transport.close()

    def _start_keepalive(self) -> None:
        self.transport.start_keepalive(self.config.keepalive_period_s, lambda: self._read_status(None),
                                       active=lambda: self.belt_commanded)

    def _configure_new_link(self) -> None:
        """comm_timeout on a link that has just answered for the first time."""
        if self.config.comm_timeout_s is None or self.transport.links_opened == self._configured_link:
            return
        if not self._configure_lock.acquire(blocking=False):
            return  # another thread is writing it
        try:
            link = self.transport.links_opened
            self._write_comm_timeout(self._comm_timeout_counts(), None)
            self._configured_link = link
            self._log.info("conveyor_comm_timeout_written", comm_timeout_s=self.config.comm_timeout_s, link=link)
        except DriverError as err:  # the next request or run command tries again
            self._log.warning("conveyor_comm_timeout_not_written", error=str(err))
        finally:
            self._configure_lock.release()

    def _write_comm_timeout(self, counts, deadline):
        self.transport.write_registers(self.config.register_map.comm_timeout, [counts], deadline)

    def _read_status(self, deadline):
        registers = self.transport.read_input_registers(self._input_first, self._input_count, deadline)
        self._configure_new_link()
        return codec.decode_status(self.config.register_map, self._input_first, registers)

    def _read_photo_eyes(self, deadline):
        bits = self.transport.read_discrete_inputs(self._eye_first, self._eye_count, deadline)
        self._configure_new_link()
        return {name: bits[address - self._eye_first] for name, address in self.config.register_map.photo_eyes.items()}

    def _read_edge_counts(self, deadline):
        first, count = self._edge_block
        words = self.transport.read_input_registers(first, count, deadline)
        self._configure_new_link()
        m = self.config.register_map
        return {name: int(words[m.edge_counts + address - first]) & 0xFFFF for name, address in m.photo_eyes.items()}

    def _write_stop_at_eye(self, value, deadline):
        self.transport.write_registers(self.config.register_map.stop_at_eye, [value], deadline)

    def _write_control(self, *, run, reverse, fault_reset, deadline):
        m = self.config.register_map
        word = codec.build_control_word(m.control_bits, run=run, reverse=reverse, fault_reset=fault_reset)
        self.transport.write_registers(m.control_word, [word], deadline)

    def _write_speed(self, speed_mm_s, deadline):
        self.transport.write_registers(self.config.register_map.speed_setpoint, [speed_mm_s], deadline)

    def _write_acceleration(self, acceleration_mm_s2, deadline):
        self.transport.write_registers(self.config.register_map.acceleration, [acceleration_mm_s2], deadline)
