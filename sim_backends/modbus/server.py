"""A pymodbus 3.16 server in its own thread, serving a datastore backed by the plant.

:class:`PlantDatastore` is a custom pymodbus datastore (the duck type of
``SimCore``: ``async_getValues``/``async_setValues``/``device_ids``); a
subclass maps tables and addresses to plant state under ``plant.lock``.
Faults of :mod:`sim_backends.faults` act here, at the point a real device
would misbehave:

* ``modbus_delay``   – the datastore awaits ``delay_s`` before answering
* ``modbus_exception`` – the datastore answers exception ``code``
* ``modbus_drop``    – the framed answer is not sent (``trace_packet`` → b"")
* ``modbus_garbage`` – the framed answer is replaced by bytes that do not parse
* ``modbus_disconnect`` – TCP: every connection is closed and the port stops
  listening until the fault ends; RTU: the device goes silent

:class:`SimService` is the handle the tests and the sim launcher hold:
``.url``, ``.stop_serving()`` / ``.resume_serving()`` (same port or pty),
``.close()`` (joins its thread, closes every socket and fd it opened).
"""

from __future__ import annotations

import asyncio
import os
import random
import threading
import tty
from typing import Any

import serial
from pymodbus.constants import ExcCodes
from pymodbus.exceptions import NoSuchIdException
from pymodbus.framer import FramerType
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.simulator import SimData, SimDevice

from sim_backends.modbus import protocol_ptymaster  # noqa: F401  (pyserial URL handler)

if "sim_backends.modbus" not in serial.protocol_handler_packages:
    serial.protocol_handler_packages.append("sim_backends.modbus")

# function code → table
TABLES = {1: "coils", 2: "discrete_inputs", 3: "holding", 4: "input", 5: "coils", 15: "coils",
          6: "holding", 16: "holding", 22: "holding", 23: "holding"}

MONITOR_PERIOD_S = 0.01
RTU_BAUDRATE = 115200  # a pty has no baud rate; the value sets pymodbus' inter-frame timing


class PlantDatastore:
    """Base of the simulated devices' register images.

    Subclasses implement ``read(table, address, count)`` and
    ``write(table, address, values)`` (called with ``plant.lock`` held) and
    return a list, ``None`` or an :class:`ExcCodes`.
    """

    target = "device"  # fault target name

    def __init__(self, plant, device_id: int, *, accept_any_id: bool) -> None:
        self.plant = plant
        self.device_id = device_id
        self.accept_any_id = accept_any_id
        self.requests = 0
        self.last_request_plant_s = plant.clock.now()

    # -- pymodbus datastore duck type ---------------------------------------
    def device_ids(self) -> list[int]:
        return [self.device_id]

    def _check_id(self, device_id: int) -> None:
        if device_id == self.device_id:
            return
        if self.accept_any_id and device_id in (0, 255):  # Modbus TCP: unit id "not used"
            return
        raise NoSuchIdException(f"device id {device_id}")

    async def _faults(self) -> ExcCodes | None:
        faults = self.plant.faults
        delay = faults.active("modbus_delay", target=self.target)
        if delay is not None:
            await asyncio.sleep(float(delay.get("delay_s", 1.0)))
        exc = faults.active("modbus_exception", target=self.target)
        if exc is not None:
            code = int(exc.get("code", 4))
            try:
                return ExcCodes(code)
            except ValueError:
                return ExcCodes.DEVICE_FAILURE
        return None

    async def async_getValues(self, device_id: int, func_code: int, address: int, count: int = 1):
        self._check_id(device_id)
        if (fault := await self._faults()) is not None:
            return fault
        table = TABLES.get(func_code)
        if table is None:
            return ExcCodes.ILLEGAL_FUNCTION
        return await self._locked(self.read, table, address, count)

    async def async_setValues(self, device_id: int, func_code: int, address: int, values) -> ExcCodes | None:
        self._check_id(device_id)
        if (fault := await self._faults()) is not None:
            return fault
        table = TABLES.get(func_code)
        if table not in ("coils", "holding"):
            return ExcCodes.ILLEGAL_FUNCTION
        return await self._locked(self.write, table, address, list(values))

    async def _locked(self, fn, *args):
        """``fn(*args)`` under ``plant.lock``, polled so the event loop never blocks on it
        (other connections, the watchdog and the fault monitor keep running)."""
        lock = self.plant.lock
        while not lock.acquire(blocking=False):
            await asyncio.sleep(0.0002)
        try:
            self._touch()
            return fn(*args)
        finally:
            lock.release()

    def _touch(self) -> None:
        self.requests += 1
        self.last_request_plant_s = self.plant.clock.now()

    # -- to fill -------------------------------------------------------------
    def read(self, table: str, address: int, count: int):
        raise NotImplementedError

    def write(self, table: str, address: int, values: list):
        raise NotImplementedError

    def tick(self) -> None:
        """Called every MONITOR_PERIOD_S from the server loop (watchdogs)."""

    def answered(self) -> None:
        """Called when an answer goes out intact (not dropped, garbled or silenced):
        a device's communication watchdog restarts here."""


def _garbage(packet: bytes) -> bytes:
    """Bytes that never frame: a wrong MBAP protocol id / wrong CRC, random body."""
    body = bytes(random.randrange(256) for _ in range(max(4, len(packet))))
    return b"\xde\xad" + body[2:]


class SimService:
    """One simulated Modbus device: a thread with an event loop and a pymodbus server."""

    def __init__(self, datastore: PlantDatastore, *, transport: str = "tcp", port: int = 0, name: str) -> None:
        if transport not in ("tcp", "rtu"):
            raise ValueError(f"transport must be 'tcp' or 'rtu', got {transport!r}")
        self.datastore = datastore
        self.transport = transport
        self.name = name
        self.port = port
        self._master_fd: int | None = None
        self._slave_fd: int | None = None
        self.slave_path = ""
        if transport == "rtu":
            self._master_fd, self._slave_fd = os.openpty()
            tty.setraw(self._slave_fd)  # no echo, no line discipline: a plain byte pipe
            self.slave_path = os.ttyname(self._slave_fd)
        self._loop = asyncio.new_event_loop()
        self._server: Any = None
        self._serving_wanted = True
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"cellctl-sim-modbus-{name}", daemon=True)
        self._thread.start()
        if not self._ready.wait(5.0):
            self.close()
            raise RuntimeError(f"simulated {name} server did not start within 5 s")
        if self._error is not None:
            err = self._error
            self.close()
            raise RuntimeError(f"simulated {name} server failed to start: {err}") from err

    @property
    def url(self) -> str:
        if self.transport == "tcp":
            return f"tcp://127.0.0.1:{self.port}"
        return f"rtu://{self.slave_path}?baudrate={RTU_BAUDRATE}"

    # -- packet hook: drop and garbage faults --------------------------------
    def _trace_packet(self, sending: bool, data: bytes) -> bytes:
        if not sending:
            return data
        faults = self.datastore.plant.faults
        target = self.datastore.target
        drop = faults.active("modbus_drop", target=target)
        if drop is not None and random.random() < float(drop.get("probability", 1.0)):
            return b""
        if self.transport == "rtu" and faults.active("modbus_disconnect", target=target) is not None:
            return b""  # a serial device that is gone is silent
        if faults.active("modbus_garbage", target=target) is not None:
            return _garbage(data)
        if data:
            self.datastore.answered()
        return data

    # -- the server thread -----------------------------------------------------
    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        try:
            self._loop.run_until_complete(self._main())
        except BaseException as err:  # reported to the starter, never lost
            self._error = err
            self._ready.set()
        finally:
            try:
                pending = [t for t in asyncio.all_tasks(self._loop) if not t.done()]
                for task in pending:
                    task.cancel()
                if pending:
                    self._loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
                self._loop.run_until_complete(self._loop.shutdown_asyncgens())
            finally:
                self._loop.close()

    def _make_server(self):
        # A placeholder device satisfies the constructor; requests go to our datastore.
        placeholder = SimDevice(self.datastore.device_id, simdata=[SimData(0, values=0)])
        if self.transport == "tcp":
            server = ModbusTcpServer(
                placeholder, address=("127.0.0.1", self.port), framer=FramerType.SOCKET,
                trace_packet=self._trace_packet,
            )
        else:
            server = ModbusSerialServer(
                placeholder, port=f"ptymaster://{self._master_fd}", framer=FramerType.RTU,
                baudrate=RTU_BAUDRATE, timeout=0.05, ignore_missing_devices=True,
                trace_packet=self._trace_packet,
            )
        server.context = self.datastore
        return server

    async def _listen(self) -> None:
        server = self._make_server()
        if not await server.listen():
            raise OSError(f"cannot listen on {self.url}")
        if self.transport == "tcp" and self.port == 0:
            self.port = server.transport.sockets[0].getsockname()[1]
        self._server = server

    async def _unlisten(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            await server.shutdown()
            await asyncio.sleep(0.02)  # let asyncio finish closing the transports

    async def _main(self) -> None:
        self._stop = asyncio.Event()
        await self._listen()
        self._ready.set()
        while not self._stop.is_set():
            disconnected = (
                self.transport == "tcp"
                and self.datastore.plant.faults.active("modbus_disconnect", target=self.datastore.target) is not None
            )
            want = self._serving_wanted and not disconnected
            if want and self._server is None:
                try:
                    await self._listen()
                except OSError:
                    pass  # port still held by the kernel; try again next tick
            elif not want and self._server is not None:
                await self._unlisten()
            try:
                self.datastore.tick()
            except Exception:  # a broken plant model must not kill the server thread
                pass
            try:
                await asyncio.wait_for(self._stop.wait(), MONITOR_PERIOD_S)
            except asyncio.TimeoutError:
                pass
        await self._unlisten()

    def _call(self, fn) -> None:
        if self._loop.is_closed() or not self._thread.is_alive():
            return
        self._loop.call_soon_threadsafe(fn)

    def stop_serving(self) -> None:
        """The device goes away (TCP: port closed; RTU: silent); the url stays valid."""
        self._serving_wanted = False
        self._wait_until(lambda: self._server is None)

    def resume_serving(self) -> None:
        """The device comes back on the same port / pty."""
        self._serving_wanted = True
        self._wait_until(lambda: self._server is not None)

    def _wait_until(self, condition, timeout_s: float = 3.0) -> None:
        done = threading.Event()
        deadline = self._loop.time() + timeout_s if not self._loop.is_closed() else 0

        def check() -> None:
            if condition() or self._loop.time() > deadline:
                done.set()
            else:
                self._loop.call_later(MONITOR_PERIOD_S, check)

        self._call(check)
        done.wait(timeout_s + 1)

    def close(self) -> None:
        """Stop the server, join the thread, close the pty."""
        if self._thread.is_alive():
            stop = getattr(self, "_stop", None)
            if stop is not None:
                self._call(stop.set)
            self._thread.join(5.0)
        for fd in (self._slave_fd, self._master_fd):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._slave_fd = self._master_fd = None

    def __enter__(self) -> "SimService":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
