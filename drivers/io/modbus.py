"""Modbus backend of :class:`~drivers.io.base.DigitalIO` (a Modbus TCP coupler; RTU works too).

Outputs are coils (FC 1 read, FC 5/15 write), inputs are discrete inputs (FC 2).
"""

from __future__ import annotations

from collections.abc import Mapping

from drivers.io import codec
from drivers.io.base import DigitalIO
from drivers.io.config import IOConfig
from drivers.modbus_transport import ModbusTransport


class ModbusDigitalIO(DigitalIO):
    """The coupler behind ``config.url``; the link opens on first use and reopens after a loss."""

    def __init__(self, config: IOConfig, *, name: str = "io", keepalive: bool = True) -> None:
        super().__init__(config, name=name, keepalive=keepalive)
        self.transport = ModbusTransport(
            config.url, device_id=config.device_id, timeout_s=config.timeout_s,
            retries=config.retries, name=name,
        )

    def _read_bits(self, table, first, count, deadline):
        if table == "inputs":
            return self.transport.read_discrete_inputs(first, count, deadline)
        return self.transport.read_coils(first, count, deadline)

    def _write_bits(self, values_by_address: Mapping[int, bool], deadline):
        for first, values in codec.runs(values_by_address):
            self.transport.write_coils(first, values, deadline)

    def _start_keepalive(self) -> None:
        first, count = self._input_first, self._input_count
        self.transport.start_keepalive(self.config.keepalive_period_s,
                                       lambda: self.transport.read_discrete_inputs(first, count, None))

    def _close_link(self) -> None:
        self.transport.close()
