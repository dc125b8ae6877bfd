"""The I/O coupler as the supervisor sees it: :class:`DigitalIO`.

Outputs and inputs are named (``config.outputs`` / ``config.inputs``, e.g.
``valve_1`` … ``valve_4``, ``compressor``, ``blow_off``, ``light_green``,
``buzzer``; ``vacuum_1`` … ``vacuum_4``, ``air_pressure_ok``,
``estop_healthy``, ``door_closed``, ``start_button``, ``reset_button``).
Pads are numbered 1-4.

The base class owns name and range checks, timeouts and logging.  The
**keep-alive** is the backend's (for Modbus the one of
:meth:`drivers.modbus_transport.ModbusTransport.start_keepalive`): the
coupler drops every output to its safe state when it sees no request for
``watchdog_s``, so the inputs are read whenever the link has been quiet for
``keepalive_period_s`` and the watchdog trips only when this process or the
link is really gone.

Life cycle: the constructor opens nothing and starts no thread;
:meth:`connect` opens the link, proves the coupler answers (an input read)
and starts the keep-alive; a request before it does the same (the first
request opens the link).  :meth:`close` ends the keep-alive (the coupler's
watchdog then makes the outputs safe) and the link; ``with io:`` = connect …
close.

A backend fills ``_read_bits``, ``_write_bits``, ``_start_keepalive`` and
``_close_link``.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping

from drivers.errors import DriverTimeoutError, InvalidArgumentError
from drivers.logs import get_logger
from drivers.io import codec
from drivers.io.codec import IOInputs
from drivers.io.config import PAD_COUNT, IOConfig


class DigitalIO(ABC):
    """Named outputs (coils) and inputs (discrete inputs) of the cell's I/O coupler."""

    def __init__(self, config: IOConfig, *, name: str = "io", keepalive: bool = True) -> None:
        self.config = config
        self.name = name
        self.output_names: tuple[str, ...] = tuple(config.outputs)
        self.input_names: tuple[str, ...] = tuple(config.inputs)
        self._input_first, self._input_count = codec.block(config.inputs)
        self._output_first, self._output_count = codec.block(config.outputs)
        self._log = get_logger(__name__, device=name)
        self.keepalive = keepalive  # False: no keep-alive (tools that take the coupler's watchdog trip)

    # ---- hooks ---------------------------------------------------------------
    @abstractmethod
    def _read_bits(self, table: str, first: int, count: int, deadline: float | None) -> list[bool]:
        """``table`` is "inputs" (discrete inputs) or "outputs" (coils)."""

    @abstractmethod
    def _write_bits(self, values_by_address: Mapping[int, bool], deadline: float | None) -> None: ...

    @abstractmethod
    def _start_keepalive(self) -> None:
        """Start reading the inputs whenever the link has been quiet for
        ``keepalive_period_s``; idempotent; called only when :attr:`keepalive`."""

    @abstractmethod
    def _close_link(self) -> None:
        """End the keep-alive and close the link."""

    # ---- life cycle ------------------------------------------------------------
    def connect(self) -> None:
        """Open the link, prove the coupler answers (an input read), start the keep-alive."""
        self._read_bits("inputs", self._input_first, self._input_count,
                        time.monotonic() + self.config.timeout_s * (self.config.retries + 1))
        self._keep_watchdog_fed()

    def close(self) -> None:
        """Stop the keep-alive (the coupler's watchdog then makes the outputs safe) and close the link."""
        self._close_link()

    def __enter__(self) -> "DigitalIO":
        self.connect()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _keep_watchdog_fed(self) -> None:
        if self.keepalive:
            self._start_keepalive()

    # ---- checks ----------------------------------------------------------------
    def _output_address(self, name: str) -> int:
        try:
            return self.config.outputs[name]
        except KeyError:
            raise InvalidArgumentError(f"{self.name}: unknown output {name!r}; known: {', '.join(self.output_names)}") from None

    @staticmethod
    def _pads(pads: Iterable[int]) -> list[int]:
        pads = list(pads)
        for pad in pads:
            if isinstance(pad, bool) or not isinstance(pad, int) or not 1 <= pad <= PAD_COUNT:
                raise InvalidArgumentError(f"pad numbers are 1..{PAD_COUNT}, got {pad!r}")
        if not pads:
            raise InvalidArgumentError("no pad given")
        return sorted(set(pads))

    # ---- the interface ---------------------------------------------------------
    def set_output(self, name: str, on: bool) -> None:
        self.set_outputs({name: on})

    def set_outputs(self, values: Mapping[str, bool]) -> None:
        """Write several named outputs (consecutive coils in one request).

        All requests of the call share one deadline, timeout_s × (retries + 1).
        """
        by_address = {self._output_address(name): bool(on) for name, on in values.items()}
        self._keep_watchdog_fed()
        self._write_bits(by_address, time.monotonic() + self.config.timeout_s * (self.config.retries + 1))
        self._log.info("io_outputs", **{name: bool(on) for name, on in values.items()})

    def set_valves(self, pads: Iterable[int], on: bool) -> None:
        """Open (on=True) or close the suction valves of ``pads`` (1-4)."""
        self.set_outputs({f"valve_{pad}": on for pad in self._pads(pads)})

    def read_inputs(self) -> IOInputs:
        self._keep_watchdog_fed()
        bits = self._read_bits("inputs", self._input_first, self._input_count, None)
        return codec.decode_inputs(self.config.inputs, self._input_first, bits)

    def read_outputs(self) -> dict[str, bool]:
        """What the coupler's coils are now (after a watchdog trip: the safe state)."""
        bits = self._read_bits("outputs", self._output_first, self._output_count, None)
        return {name: bits[address - self._output_first] for name, address in self.config.outputs.items()}

    def safe_state(self, *, keep: Iterable[str] = ()) -> None:
        """Every output to its configured safe value (default off), except those in ``keep``.

        ``keep=("valve_1", ...)`` leaves the valves of a held item open so that
        it is not dropped (the supervisor's E-stop rule).
        """
        keep = set(keep)
        for name in keep:
            self._output_address(name)  # unknown names are an InvalidArgumentError
        self.set_outputs({name: self.config.safe_value(name) for name in self.output_names if name not in keep})

    def wait_inputs(self, predicate, timeout_s: float, what: str) -> IOInputs:
        """Poll the inputs until ``predicate(inputs)``; DriverTimeoutError naming ``what``."""
        if not (isinstance(timeout_s, (int, float)) and timeout_s > 0 and math.isfinite(timeout_s)):
            raise InvalidArgumentError(f"timeout_s must be a positive number of seconds, got {timeout_s!r}")
        deadline = time.monotonic() + timeout_s
        message = f"{what} not seen within {timeout_s:g} s"
        while True:
            try:
                bits = self._read_bits("inputs", self._input_first, self._input_count, deadline)
            except DriverTimeoutError as err:
                if time.monotonic() >= deadline - 0.002:
                    raise DriverTimeoutError(message, device=self.name) from err
                raise
            inputs = codec.decode_inputs(self.config.inputs, self._input_first, bits)
            if predicate(inputs):
                return inputs
            if time.monotonic() + self.config.poll_period_s > deadline:
                raise DriverTimeoutError(f"{message} (last: {_describe(inputs)})", device=self.name)
            time.sleep(self.config.poll_period_s)

    def wait_vacuum(self, pads: Iterable[int], timeout_s: float, *, present: bool = True) -> IOInputs:
        """Wait until the vacuum switches of ``pads`` all read ``present``."""
        pads = self._pads(pads)
        state = "vacuum" if present else "vacuum released"
        return self.wait_inputs(
            lambda i: all(i.vacuum[p - 1] == present for p in pads),
            timeout_s,
            f"{state} on pad(s) {', '.join(map(str, pads))}",
        )


def _describe(inputs: IOInputs) -> str:
    return ", ".join(f"{k}={int(v)}" for k, v in inputs.signals.items())
