"""The Modbus link shared by the conveyor and I/O drivers (pymodbus sync client).

Why the *sync* client: every exchange of these drivers is one short
request/response (a few registers or coils every 10-100 ms), issued by the
caller's thread or by one keep-alive thread.  The sync client needs no event
loop thread of our own (nothing to leak, nothing to join), its socket/serial
port is serialised by one lock here, and each attempt is bounded by a timeout
that this module sets itself, so a call never blocks longer than
``timeout_s × (retries + 1)`` or the caller's deadline, whichever is shorter.

Retries are done here, not by pymodbus, for two reasons: the per-attempt
timeout is cut to the caller's remaining time, and after a failed attempt the
link is closed so that a late answer can never be taken for the next request
(Modbus RTU has no transaction id).  The next call reopens the link: that is
the automatic reconnect when the device comes back.

**Keep-alive.**  Both Modbus devices of the cell drop their outputs (the
coupler) or stop the belt (the conveyor drive) when they see no request for a
while: their communication-loss watchdog.  :meth:`ModbusTransport.start_keepalive`
runs one daemon thread that sends a cheap request whenever the link has been
quiet for ``period_s`` (while ``active()`` says it is needed), so the
watchdog trips only when this process or the link is really gone.  One
implementation for every Modbus driver; :meth:`ModbusTransport.close` joins it.

Library exceptions become the DriverError tree:

* no TCP connection / serial port → :class:`~drivers.errors.NotConnectedError`
* no answer within the timeout → :class:`~drivers.errors.DriverTimeoutError`
* bytes arrived but never formed a valid frame (bad CRC, bad MBAP header) →
  :class:`~drivers.errors.ProtocolError`
* an exception response → :class:`~drivers.errors.DeviceFaultError` naming the
  Modbus exception code (``MODBUS_EXCEPTIONS``)

URLs (parsed by :func:`parse_url`)::

    tcp://127.0.0.1:5020
    rtu:///dev/ttyUSB0?baudrate=115200&parity=E&bytesize=8&stopbits=1
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from urllib.parse import parse_qs, urlsplit

from drivers.errors import (
    DeviceFaultError,
    DriverConfigError,
    DriverError,
    DriverTimeoutError,
    NotConnectedError,
    ProtocolError,
)
from drivers.logs import get_logger

# Modbus Application Protocol v1.1b3, section 7 (exception codes).
MODBUS_EXCEPTIONS: dict[int, str] = {
    1: "ILLEGAL FUNCTION",
    2: "ILLEGAL DATA ADDRESS",
    3: "ILLEGAL DATA VALUE",
    4: "SERVER DEVICE FAILURE",
    5: "ACKNOWLEDGE",
    6: "SERVER DEVICE BUSY",
    8: "MEMORY PARITY ERROR",
    10: "GATEWAY PATH UNAVAILABLE",
    11: "GATEWAY TARGET DEVICE FAILED TO RESPOND",
}

_PARITIES = {"N", "E", "O"}


@dataclass(frozen=True)
class Endpoint:
    """Where a Modbus device is: TCP host/port or a serial port with its settings."""

    scheme: str  # "tcp" or "rtu"
    host: str = ""
    port: int = 502
    serial_port: str = ""
    baudrate: int = 19200
    parity: str = "N"
    bytesize: int = 8
    stopbits: int = 1

    def __str__(self) -> str:
        if self.scheme == "tcp":
            return f"tcp://{self.host}:{self.port}"
        return f"rtu://{self.serial_port}"


def parse_url(url: str, *, key: str = "url") -> Endpoint:
    """Parse a device URL; a bad one is a DriverConfigError naming ``key``.

    >>> parse_url("tcp://127.0.0.1:5020")
    Endpoint(scheme='tcp', host='127.0.0.1', port=5020, serial_port='', baudrate=19200, parity='N', bytesize=8, stopbits=1)
    >>> e = parse_url("rtu:///dev/ttyUSB0?baudrate=115200&parity=E")
    >>> (e.serial_port, e.baudrate, e.parity, str(e))
    ('/dev/ttyUSB0', 115200, 'E', 'rtu:///dev/ttyUSB0')
    >>> parse_url("tcp://plc")  # the Modbus TCP port is the default
    Endpoint(scheme='tcp', host='plc', port=502, serial_port='', baudrate=19200, parity='N', bytesize=8, stopbits=1)
    >>> parse_url("udp://x:1", key="conveyor.url")
    Traceback (most recent call last):
    ...
    drivers.errors.DriverConfigError: conveyor.url: unsupported scheme 'udp' in 'udp://x:1'; use tcp://host:port or rtu:///dev/ttyX?baudrate=...
    >>> parse_url("rtu:///dev/ttyS0?parity=X")
    Traceback (most recent call last):
    ...
    drivers.errors.DriverConfigError: url: parity must be one of E, N, O (got 'X')
    """
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError as err:
        raise DriverConfigError(f"{key}: not a valid URL {url!r}: {err}") from err
    if parts.scheme == "tcp":
        if not parts.hostname:
            raise DriverConfigError(f"{key}: no host in {url!r}; expected tcp://host:port")
        return Endpoint("tcp", host=parts.hostname, port=port or 502)
    if parts.scheme == "rtu":
        path = parts.path
        if not path:
            raise DriverConfigError(f"{key}: no serial port in {url!r}; expected rtu:///dev/ttyX")
        query = {k: v[-1] for k, v in parse_qs(parts.query).items()}
        unknown = set(query) - {"baudrate", "parity", "bytesize", "stopbits"}
        if unknown:
            raise DriverConfigError(f"{key}: unknown serial option(s) {', '.join(sorted(unknown))} in {url!r}")
        parity = query.get("parity", "N").upper()
        if parity not in _PARITIES:
            raise DriverConfigError(f"{key}: parity must be one of {', '.join(sorted(_PARITIES))} (got {parity!r})")
        numbers = {}
        for name, default, allowed in (
            ("baudrate", 19200, None),
            ("bytesize", 8, {7, 8}),
            ("stopbits", 1, {1, 2}),
        ):
            text = query.get(name, str(default))
            try:
                value = int(text)
            except ValueError:
                raise DriverConfigError(f"{key}: {name} must be an integer (got {text!r})") from None
            if value <= 0 or (allowed and value not in allowed):
                raise DriverConfigError(f"{key}: {name} {value} is not possible")
            numbers[name] = value
        return Endpoint("rtu", serial_port=path, parity=parity, **numbers)
    raise DriverConfigError(
        f"{key}: unsupported scheme {parts.scheme!r} in {url!r}; "
        "use tcp://host:port or rtu:///dev/ttyX?baudrate=..."
    )


def exception_text(code: int) -> str:
    """``"exception 2 (ILLEGAL DATA ADDRESS)"``.

    >>> exception_text(4)
    'exception 4 (SERVER DEVICE FAILURE)'
    >>> exception_text(99)
    'exception 99 (unknown code)'
    """
    return f"exception {code} ({MODBUS_EXCEPTIONS.get(code, 'unknown code')})"


class ModbusTransport:
    """One Modbus device behind one link; thread-safe; reconnects on demand.

    Every method takes an optional ``deadline`` (``time.monotonic()`` value):
    no attempt is started after it and no attempt lasts beyond it.
    """

    def __init__(
        self,
        url: str,
        *,
        device_id: int = 1,
        timeout_s: float = 0.5,
        retries: int = 1,
        name: str = "modbus",
    ) -> None:
        self.endpoint = parse_url(url, key=f"{name}.url")
        self.url = url
        self.device_id = device_id
        self.timeout_s = float(timeout_s)
        self.retries = int(retries)
        self.name = name
        self._lock = threading.RLock()
        self._client = None
        self._received = bytearray()  # raw bytes of the current attempt (trace hook)
        self._closed = False
        self.last_traffic_s = 0.0  # monotonic time of the last good answer
        self.links_opened = 0  # counts new links: a device may need its parameters again
        self._log = get_logger(__name__, device=name, url=str(self.endpoint))
        # Keep-alive (start_keepalive): failures counted, the last one kept until a request succeeds.
        self.keepalive_failures = 0
        self.last_keepalive_error: DriverError | None = None
        self._keepalive_thread: threading.Thread | None = None
        self._keepalive_stop = threading.Event()
        self._keepalive_lock = threading.Lock()

    @property
    def quiet_for_s(self) -> float:
        """Seconds since the device last answered."""
        return time.monotonic() - self.last_traffic_s

    # -- keep-alive ------------------------------------------------------------
    def start_keepalive(self, period_s: float, request: Callable[[], object], *,
                        active: Callable[[], bool] = lambda: True) -> None:
        """Call ``request()`` (one cheap read) whenever ``active()`` and the link
        has been quiet for ``period_s``; idempotent; no thread after :meth:`close`.

        The thread wakes every ``min(period_s / 4, 25 ms)``, so a gap between
        requests is at most ~1.25 ``period_s``.  A failed request is counted in
        :attr:`keepalive_failures`, kept in :attr:`last_keepalive_error`, logged
        once until it recovers, and the next try waits a period (no hammering a
        dead link).
        """
        with self._keepalive_lock:
            if self._keepalive_thread is not None or self._closed:
                return
            self._keepalive_stop.clear()
            self._keepalive_thread = threading.Thread(
                target=self._keepalive, args=(period_s, request, active), name=f"{self.name}-keepalive", daemon=True,
            )
            self._keepalive_thread.start()

    def stop_keepalive(self) -> None:
        """End the keep-alive thread and join it (the device's watchdog then acts)."""
        self._keepalive_stop.set()
        with self._keepalive_lock:
            thread, self._keepalive_thread = self._keepalive_thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=5.0)

    @property
    def keepalive_running(self) -> bool:
        return self._keepalive_thread is not None

    def _keepalive(self, period_s: float, request: Callable[[], object], active: Callable[[], bool]) -> None:
        while not self._keepalive_stop.wait(min(period_s / 4, 0.025)):
            if not active() or self.quiet_for_s < period_s:
                continue
            try:
                # No deadline of its own: waiting for the link lock means another
                # request is feeding the watchdog anyway; the request bound applies.
                request()
                if self.last_keepalive_error is not None:
                    self._log.info("modbus_keepalive_recovered")
                self.last_keepalive_error = None
            except DriverError as err:
                self.keepalive_failures += 1
                if self.last_keepalive_error is None:
                    self._log.warning("modbus_keepalive_failed", error=str(err))
                self.last_keepalive_error = err
                self._keepalive_stop.wait(period_s)

    # -- link management ---------------------------------------------------
    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            # pymodbus passes the whole buffer received so far for this request.
            self._received[:] = data
        return data

    def _make_client(self):
        # pymodbus logs every failed request itself (with hex dumps); this module
        # reports the same failure once, translated.  An explicit level set by the
        # application is left alone.
        pymodbus_log = logging.getLogger("pymodbus")
        if pymodbus_log.level == logging.NOTSET:
            pymodbus_log.setLevel(logging.CRITICAL)
        try:
            from pymodbus.client import ModbusSerialClient, ModbusTcpClient
            from pymodbus.framer import FramerType
        except ModuleNotFoundError as err:  # the [modbus] extra is missing
            raise DriverConfigError(f"{self.name}: needs the Python package 'pymodbus': pip install 'cellctl[modbus]'") from err
        ep = self.endpoint
        if ep.scheme == "tcp":
            client = ModbusTcpClient(
                ep.host, port=ep.port, timeout=self.timeout_s, retries=0,
                trace_packet=self._trace_packet, framer=FramerType.SOCKET,
            )
        else:
            client = ModbusSerialClient(
                ep.serial_port, framer=FramerType.RTU, baudrate=ep.baudrate,
                parity=ep.parity, bytesize=ep.bytesize, stopbits=ep.stopbits,
                timeout=self.timeout_s, retries=0, trace_packet=self._trace_packet,
            )
        # We close the link after every failed attempt ourselves; stop pymodbus
        # from counting "no response" towards its own disconnect logic.
        client.set_max_no_responses(1_000_000)
        return client

    def _drop_link(self) -> None:
        if self._client is not None:
            try:
                self._client.close()
            except Exception:  # closing a dead socket/port may raise; it is closed anyway
                pass
            self._client = None

    def close(self) -> None:
        """Stop the keep-alive and close the link; later calls raise NotConnectedError."""
        self.stop_keepalive()
        with self._lock:
            self._closed = True
            self._drop_link()

    def reopen(self) -> None:
        """Allow calls again after :meth:`close`."""
        with self._lock:
            self._closed = False

    # -- one exchange with attempts and error translation ---------------------
    def _set_attempt_timeout(self, timeout_s: float) -> None:
        client = self._client
        client.comm_params.timeout_connect = timeout_s
        client.transaction.comm_params.timeout_connect = timeout_s
        if self.endpoint.scheme == "rtu" and client.socket is not None:
            client.socket.timeout = timeout_s  # pyserial read timeout

    def _exchange(self, what: str, call, deadline: float | None):
        """Run ``call(client)`` with attempts; return the pymodbus response."""
        from pymodbus.exceptions import ConnectionException, ModbusException

        with self._lock:
            if self._closed:
                raise NotConnectedError(f"{what}: link {self.endpoint} is closed", device=self.name)
            attempts = self.retries + 1
            last_error: Exception | None = None
            for attempt in range(attempts):
                now = time.monotonic()
                budget = self.timeout_s if deadline is None else min(self.timeout_s, deadline - now)
                if budget <= 0.001:
                    break
                self._received.clear()
                if self._client is None:
                    self._client = self._make_client()
                    self.links_opened += 1
                self._set_attempt_timeout(budget)
                try:
                    if not self._client.connect():
                        raise NotConnectedError(
                            f"{what}: cannot connect to {self.endpoint} (device off, unplugged or refusing)",
                            device=self.name,
                        )
                    response = call(self._client)
                except NotConnectedError as err:
                    self._drop_link()
                    last_error = err
                    continue
                except ConnectionException as err:
                    self._drop_link()
                    last_error = NotConnectedError(f"{what}: link to {self.endpoint} lost", device=self.name)
                    last_error.__cause__ = err
                    continue
                except ModbusException as err:
                    garbage = bytes(self._received)
                    self._drop_link()  # a late answer must not be taken for the next request
                    if garbage:
                        last_error = ProtocolError(
                            f"{what}: {len(garbage)} byte(s) from {self.endpoint} are not a valid Modbus "
                            f"{'TCP' if self.endpoint.scheme == 'tcp' else 'RTU'} frame: {garbage[:16].hex(' ')}",
                            device=self.name,
                        )
                    else:
                        last_error = DriverTimeoutError(
                            f"{what}: no answer from device {self.device_id} at {self.endpoint} within {budget:.3g} s",
                            device=self.name,
                        )
                    last_error.__cause__ = err
                    continue
                except OSError as err:  # pyserial/termios errors not wrapped by pymodbus
                    self._drop_link()
                    last_error = NotConnectedError(f"{what}: {self.endpoint}: {err}", device=self.name)
                    last_error.__cause__ = err
                    continue
                if response.isError():
                    code = int(getattr(response, "exception_code", 0))
                    self.last_traffic_s = time.monotonic()
                    fault = DeviceFaultError(
                        f"{what}: device {self.device_id} answered Modbus {exception_text(code)}",
                        device=self.name,
                    )
                    fault.exception_code = code  # 2 = no such address: drivers name the setting to change
                    raise fault
                self.last_traffic_s = time.monotonic()
                if attempt:
                    self._log.info("modbus_recovered", request=what, attempt=attempt + 1)
                return response
            if last_error is None:
                last_error = DriverTimeoutError(f"{what}: no time left before the caller's deadline", device=self.name)
            self._log.warning("modbus_failed", request=what, error=str(last_error))
            raise last_error

    # -- the function codes the drivers use --------------------------------------
    def _check_count(self, what: str, values: Sequence, count: int) -> list:
        if len(values) < count:
            raise ProtocolError(f"{what}: asked for {count} values, device sent {len(values)}", device=self.name)
        return list(values[:count])

    def read_holding_registers(self, address: int, count: int, deadline: float | None = None) -> list[int]:
        what = f"read holding registers {address}..{address + count - 1}"
        r = self._exchange(what, lambda c: c.read_holding_registers(address, count=count, device_id=self.device_id), deadline)
        return self._check_count(what, r.registers, count)

    def read_input_registers(self, address: int, count: int, deadline: float | None = None) -> list[int]:
        what = f"read input registers {address}..{address + count - 1}"
        r = self._exchange(what, lambda c: c.read_input_registers(address, count=count, device_id=self.device_id), deadline)
        return self._check_count(what, r.registers, count)

    def read_discrete_inputs(self, address: int, count: int, deadline: float | None = None) -> list[bool]:
        what = f"read discrete inputs {address}..{address + count - 1}"
        r = self._exchange(what, lambda c: c.read_discrete_inputs(address, count=count, device_id=self.device_id), deadline)
        return [bool(b) for b in self._check_count(what, r.bits, count)]

    def read_coils(self, address: int, count: int, deadline: float | None = None) -> list[bool]:
        what = f"read coils {address}..{address + count - 1}"
        r = self._exchange(what, lambda c: c.read_coils(address, count=count, device_id=self.device_id), deadline)
        return [bool(b) for b in self._check_count(what, r.bits, count)]

    def write_registers(self, address: int, values: Sequence[int], deadline: float | None = None) -> None:
        values = [int(v) for v in values]
        for v in values:
            if not 0 <= v <= 0xFFFF:
                raise ValueError(f"register value {v} outside 0..65535")
        what = f"write holding registers {address}..{address + len(values) - 1}"
        if len(values) == 1:  # FC 6: accepted by every drive, FC 16 is not
            self._exchange(what, lambda c: c.write_register(address, values[0], device_id=self.device_id), deadline)
        else:
            self._exchange(what, lambda c: c.write_registers(address, values, device_id=self.device_id), deadline)

    def write_coils(self, address: int, values: Sequence[bool], deadline: float | None = None) -> None:
        values = [bool(v) for v in values]
        what = f"write coils {address}..{address + len(values) - 1}"
        if len(values) == 1:  # FC 5
            self._exchange(what, lambda c: c.write_coil(address, values[0], device_id=self.device_id), deadline)
        else:  # FC 15
            self._exchange(what, lambda c: c.write_coils(address, values, device_id=self.device_id), deadline)
