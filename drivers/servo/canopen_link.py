"""CANopen backend of the servo link: ``canopen`` 2.4 on a python-can 4.x bus.

Bus by config: ``interface: virtual`` (python-can's in-process bus, tests),
``slcan`` (USB-serial adapters speaking Lawicel ASCII, e.g. /dev/ttyACM0;
also the simulated adapter on a pty), ``socketcan`` (can0 on the cell PC).

Connect: NMT reset communication → wait for the seven boot-up messages →
SDO configuration per drive (heartbeat producer 0x1017, consumer 0x1016:01 on
the master's heartbeat, quick stop option 0x605A, following error window
0x6065, interpolation period 0x60C2, the joint's mode 0x6060: CSP = 8, or
IP = 7 with linear interpolation 0x60C0 = 0; PDO mapping with the CiA 301
procedure: disable, clear, map, count, enable; RPDO1's set-point is 0x607A
in CSP, the interpolation data record 0x60C1:01 in IP) → NMT start.
Then the base class's cycle thread sends per period the seven RPDO1s and one
SYNC; the drives answer each SYNC with TPDO1 (and TPDO2 every
``tpdo2_every_n_sync`` SYNCs).  With ``kernel_sync`` (socketcan only, off by
default) the SYNC comes from the kernel's broadcast manager instead
(canopen's SyncProducer over python-can's ``send_periodic``, which on
socketcan is a BCM task), so a stall of this process delays no SYNC; the
cycle thread then sends only the RPDOs, not locked in phase with the SYNC.
Only the virtual bus's thread-based ``send_periodic`` runs it in the tests:
the kernel's own timing is untested here (no vcan).

A supervisor thread does the blocking repairs: a drive that boots again
(power cycle, reset) is configured again; a bus that failed (adapter
unplugged, serial error) is reopened every ``reconnect_interval_s``.
"""

from __future__ import annotations

import struct
import threading
import time
from collections import deque

import can
import canopen
from can.interfaces.slcan import slcanBus
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from drivers.errors import (
    DeviceFaultError,
    DriverError,
    DriverTimeoutError,
    NotConnectedError,
    ProtocolError,
)
from drivers.servo import cia402 as c
from drivers.servo.link import ServoLink
from drivers.servo.config import ServoConfig
from drivers.servo.dictionary import build_object_dictionary, encode_value

try:  # pyserial comes with the slcan interface; its errors are translated too
    from serial import SerialException
except ImportError:  # pragma: no cover
    SerialException = OSError  # type: ignore[misc,assignment]

_BUS_ERRORS = (can.CanError, SerialException, OSError, ValueError)

_HEX_DIGITS = frozenset("0123456789ABCDEFabcdef")
_FRAME_HEADS = "tTrRdDbBx"  # the line types python-can's parser turns into messages


def is_frame_line(line: str) -> bool:
    """A classic CAN frame line exactly as Lawicel defines it (terminator included).

    python-can's parser also takes lines like ``t1238AB`` (8 bytes announced,
    1 given), ``t 120`` (``int()`` skips blanks) and CAN FD lines; on this bus
    those are garbage.

    >>> is_frame_line("t58184B41600037020000\\r"), is_frame_line("t1238AB\\r"), is_frame_line("r7FF0\\r")
    (True, False, True)
    """
    body, head = line[:-1], line[:1]
    id_digits = {"t": 3, "r": 3, "T": 8, "R": 8}.get(head)
    if id_digits is None or len(body) < 2 + id_digits:
        return False
    ident, dlc, payload = body[1 : 1 + id_digits], body[1 + id_digits], body[2 + id_digits :]
    if not _HEX_DIGITS.issuperset(ident) or int(ident, 16) > (0x7FF if id_digits == 3 else 0x1FFFFFFF):
        return False
    if dlc not in "012345678":
        return False
    expected = 0 if head in "rR" else 2 * int(dlc)
    return len(payload) == expected and _HEX_DIGITS.issuperset(payload)


class TolerantSlcanBus(slcanBus):
    """python-can's slcan bus, but a malformed line is counted, not fatal.

    The stock parser raises ValueError/IndexError on e.g. ``t12Z…`` and that
    kills the Notifier thread; here it becomes a protocol error the link reports.
    """

    def __init__(self, *args, on_garbage=None, **kwargs) -> None:
        self._on_garbage = on_garbage
        # The first line after opening may be the tail of a frame that a
        # previous reader (a killed controller) left half read in the port.
        self._synced = False
        super().__init__(*args, **kwargs)

    def _read(self, timeout):
        """One line (ending CR or BEL), reading whole chunks: the stock reader
        takes one byte per call, too slow for 7 drives at 250 Hz."""
        import serial

        expiry = serial.Timeout(timeout)
        buffer = self._buffer
        port = self.serialPortOrig
        try:
            while True:
                for i, byte in enumerate(buffer):
                    if byte == 0x0D or byte == 0x07:
                        line = buffer[: i + 1].decode("ascii", "replace")
                        del buffer[: i + 1]
                        synced, self._synced = self._synced, True
                        if not synced and not is_frame_line(line):
                            return None  # a previous reader's half frame: not garbage on the bus
                        if line[0] in _FRAME_HEADS and not is_frame_line(line):
                            if self._on_garbage is not None:
                                self._on_garbage(f"malformed SLCAN line {line[:32]!r}")
                            return None
                        return line
                data = port.read(max(1, port.in_waiting))
                if data:
                    buffer.extend(data)
                elif expiry.expired():
                    return None
        except (serial.SerialException, OSError) as err:
            raise can.CanOperationError(f"Could not read from serial device: {err}") from err

    def _recv_internal(self, timeout):
        try:
            return super()._recv_internal(timeout)
        except (ValueError, IndexError) as err:
            if self._on_garbage is not None:
                self._on_garbage(f"malformed SLCAN line ({err})")
            return None, False


class _BusErrorListener(can.Listener):
    """Receives the Notifier's read errors, so its thread logs nothing and
    the link's supervisor reopens the bus (see ``CanopenServoLink._supervise``)."""

    def __init__(self, on_error) -> None:
        self._on_error = on_error

    def on_message_received(self, msg) -> None:
        return None

    def on_error(self, exc: Exception) -> None:
        self._on_error(exc)


class CanopenServoLink(ServoLink):
    """The seven PA-10 drives as canopen RemoteNodes; see :mod:`drivers.servo.link`."""

    def __init__(self, config: ServoConfig | None = None, *, clock=None) -> None:
        super().__init__(config, clock=clock)
        self._network: canopen.Network | None = None
        self._nodes: list[canopen.RemoteNode] = []
        self._sdo_locks = [threading.Lock() for _ in self.joint_names]
        self._heartbeat_seen: list[float | None] = [None] * len(self.joint_names)
        self._ready = [False] * len(self.joint_names)  # configured and started since the last (re)boot
        self._booted: set[int] = set()
        self._configured = False
        self._next_master_heartbeat = 0.0
        self._bus_failed: str | None = None
        self._garbage: deque[tuple[float, str]] = deque(maxlen=32)
        self.protocol_errors = 0
        self._supervisor: threading.Thread | None = None
        self._supervisor_wake = threading.Event()
        self._supervisor_stop = threading.Event()
        self._network_lock = threading.Lock()  # swaps of self._network
        self.reconnects = 0
        self._kernel_sync_running = False  # kernel_sync: the bus's periodic SYNC task is started

    # ------------------------------------------------------------- the bus
    def _make_bus(self) -> can.BusABC:
        cfg = self.config
        try:
            if cfg.interface == "slcan":
                return TolerantSlcanBus(
                    channel=cfg.channel,
                    bitrate=cfg.bitrate,
                    tty_baudrate=cfg.tty_baudrate,
                    sleep_after_open=cfg.slcan_sleep_after_open_s,
                    on_garbage=self._record_garbage,
                )
            if cfg.interface == "socketcan":
                return can.Bus(interface="socketcan", channel=cfg.channel, bitrate=cfg.bitrate)
            return can.Bus(interface="virtual", channel=cfg.channel, receive_own_messages=False)
        except _BUS_ERRORS as err:
            raise NotConnectedError(f"cannot open the CAN bus: {err}", device=self.device) from err

    def _open_network(self) -> None:
        bus = self._make_bus()
        network = canopen.Network(bus)
        network.NOTIFIER_CYCLE = 0.05  # close() within 50 ms, not the default 1 s
        network.NOTIFIER_SHUTDOWN_TIMEOUT = 1.0
        network.listeners.append(_BusErrorListener(self._on_bus_error))
        nodes = []
        for j, joint in enumerate(self.config.joints):
            node = canopen.RemoteNode(joint.node, build_object_dictionary())
            node.sdo.RESPONSE_TIMEOUT = self.config.sdo_timeout_s
            network.add_node(node)
            network.subscribe(c.COB_TPDO1 + joint.node, self._tpdo1_callback(j))
            network.subscribe(c.COB_TPDO2 + joint.node, self._tpdo2_callback(j))
            network.subscribe(c.COB_HEARTBEAT + joint.node, self._heartbeat_callback(j))
            network.subscribe(c.COB_EMCY + joint.node, self._emcy_callback(j))
            nodes.append(node)
        try:
            network.connect()
        except _BUS_ERRORS as err:
            bus.shutdown()
            raise NotConnectedError(f"cannot start receiving on the CAN bus: {err}", device=self.device) from err
        with self._network_lock:
            self._network = network
            self._nodes = nodes
            self._bus_failed = None

    def _close_network(self) -> None:
        with self._network_lock:
            network, self._network = self._network, None
        if network is None:
            return
        try:
            network.disconnect()
        except Exception as err:  # a dead serial port may fail to close; the notifier is stopped first
            self.log.warning("closing the CAN bus failed", error=repr(err))

    def _send(self, cob_id: int, data: bytes) -> None:
        network = self._network
        if network is None or self._bus_failed:
            raise NotConnectedError(f"CAN bus down: {self._bus_failed or 'not open'}", device=self.device)
        try:
            network.send_message(cob_id, data)
        except _BUS_ERRORS as err:
            self._bus_failed = f"write failed: {err}"
            self._supervisor_wake.set()
            raise NotConnectedError(f"CAN bus write failed: {err}", device=self.device) from err
        except RuntimeError as err:  # canopen re-raises the notifier thread's death here
            self._bus_failed = f"receive thread stopped: {err}"
            self._supervisor_wake.set()
            raise NotConnectedError(f"CAN bus receive failed: {err}", device=self.device) from err

    # ---------------------------------------------------------- callbacks
    def _tpdo1_callback(self, j: int):
        return self._pdo_callback(j, "TPDO1", c.TPDO1_SIZE, c.unpack_tpdo1, self._on_tpdo1)

    def _tpdo2_callback(self, j: int):
        return self._pdo_callback(j, "TPDO2", c.TPDO2_SIZE, c.unpack_tpdo2, self._on_tpdo2)

    def _pdo_callback(self, j: int, name: str, size: int, unpack, handle):
        """A TPDO of joint ``j``: a payload of the wrong length is garbage, not a value."""

        def callback(can_id, data, timestamp):
            if len(data) != size:
                self._record_garbage(f"{name} of joint {self.joint_names[j]} has {len(data)} bytes, expected {size}")
                return
            handle(j, *unpack(bytes(data)))

        return callback

    def _heartbeat_callback(self, j: int):
        def callback(can_id, data, timestamp):
            if len(data) != 1:
                self._record_garbage(f"heartbeat of joint {self.joint_names[j]} has {len(data)} bytes")
                return
            self._heartbeat_seen[j] = time.monotonic()
            if data[0] == c.HEARTBEAT_BOOTUP:
                self._booted.add(j)
                if self._configured:  # a drive restarted: configure it again
                    self._supervisor_wake.set()

        return callback

    def _emcy_callback(self, j: int):
        def callback(can_id, data, timestamp):
            if len(data) != 8:
                self._record_garbage(f"EMCY of joint {self.joint_names[j]} has {len(data)} bytes")
                return
            code = data[0] | (data[1] << 8)
            if code:
                self._error_code[j] = code
                self.log.error("drive emergency", joint=self.joint_names[j], error_code=f"0x{code:04X}")

        return callback

    def _on_bus_error(self, exc: Exception) -> None:
        if not self._bus_failed:
            self._bus_failed = f"receive failed: {exc}"
            self.log.error("CAN bus receive failed", error=str(exc))
        self._supervisor_wake.set()
        time.sleep(0.01)  # the Notifier retries at once; do not spin until the supervisor closes it

    def _record_garbage(self, what: str) -> None:
        self.protocol_errors += 1
        self._garbage.append((time.monotonic(), what))

    def _health_error(self) -> DriverError | None:
        if self._bus_failed:
            return NotConnectedError(f"CAN bus down ({self._bus_failed}); reconnecting", device=self.device)
        if self._garbage:
            at, what = self._garbage[-1]
            if time.monotonic() - at < self.config.heartbeat_timeout_s:
                return ProtocolError(f"garbage on the bus: {what}", device=self.device)
        return None

    # -------------------------------------------------------------- hooks
    def _open(self, deadline: float) -> None:
        self._open_network()
        try:
            self._start_drives(range(len(self.joint_names)), reset=True, deadline=deadline)
        except DriverError:
            self._close_network()
            raise
        self._configured = True
        self._supervisor_stop.clear()
        self._supervisor = threading.Thread(target=self._supervise, name="servo-supervisor", daemon=True)
        self._supervisor.start()

    def _close(self) -> None:
        self._configured = False
        self._supervisor_stop.set()
        self._supervisor_wake.set()
        if self._supervisor is not None:
            self._supervisor.join(timeout=5.0)
            self._supervisor = None
        self._stop_kernel_sync()
        if self._network is not None and not self._bus_failed:
            try:  # drives back to pre-operational: no PDOs, brakes by the power state of each drive
                self._send(c.COB_NMT, bytes([c.NMT_PRE_OPERATIONAL, 0]))
            except DriverError:
                pass
        self._close_network()

    def _start_drives(self, joints, *, reset: bool, deadline: float | None = None) -> None:
        """(NMT reset), configure each drive by SDO, NMT start."""
        joints = list(joints)
        self._mark_not_ready(joints)
        deadline = deadline or time.monotonic() + self.config.connect_timeout_s
        if reset:
            self._booted.clear()
            self._send(c.COB_NMT, bytes([c.NMT_RESET_COMMUNICATION, 0]))
            while not all(j in self._booted for j in joints):
                if time.monotonic() > deadline:
                    missing = [f"{self.joint_names[j]} (node {self.config.joints[j].node})"
                               for j in joints if j not in self._booted]
                    raise NotConnectedError(f"no boot-up message from {', '.join(missing)}", device=self.device)
                time.sleep(0.005)
        for j in joints:
            self._configure_drive(j, deadline)
            self._booted.discard(j)
        for j in joints:
            self._send(c.COB_NMT, bytes([c.NMT_START, self.config.joints[j].node]))
        now = time.monotonic()
        for j in joints:
            self._heartbeat_seen[j] = now  # supervision starts now
            self._ready[j] = True

    def _mark_not_ready(self, joints) -> None:
        with self._lock:
            for j in joints:
                self._ready[j] = False
                self._set_connected(j, False, "being configured")

    def _configure_drive(self, j: int, deadline: float) -> None:
        cfg = self.config
        node = cfg.joints[j].node
        scale = self._scales[j]
        # The cycle in the clock's seconds as it really runs: period_s, or more
        # when min_real_period_s wins with a fast plant clock (see base.py, "Clock and K").
        period_ms = self._real_period_s() * float(getattr(self.clock, "speed", 1.0) or 1.0) * 1000.0
        # 0x60C2: value × 10^index s; 0.1 ms resolution below 25.5 ms.
        period_value, period_index = (round(period_ms * 10), -4) if period_ms * 10 <= 255 else (round(period_ms), -3)
        writes = [
            (c.PRODUCER_HEARTBEAT_TIME, 0, round(cfg.drive_heartbeat_s * 1000)),
            (c.CONSUMER_HEARTBEAT_TIME, 1, c.heartbeat_consumer_entry(cfg.master_node_id,
                                                                       round(cfg.heartbeat_timeout_s * 1000))),
            (c.QUICK_STOP_OPTION_CODE, 0, cfg.quick_stop_option_code),
            (c.FOLLOWING_ERROR_WINDOW, 0, max(1, round(cfg.following_error_window_rad * scale.counts_per_rad))),
            (c.INTERPOLATION_TIME_PERIOD, 1, period_value),
            (c.INTERPOLATION_TIME_PERIOD, 2, period_index),
        ]
        mode = self._operating_mode[j]
        if mode == c.MODE_IP:
            # Before 0x6060: a drive without linear interpolation aborts this write.
            writes.append((c.INTERPOLATION_SUB_MODE_SELECT, 0, c.IP_SUB_MODE_LINEAR))
        writes.append((c.MODES_OF_OPERATION, 0, mode))
        pdos = (
            (c.RPDO1_COMMUNICATION, c.RPDO1_MAPPING, c.COB_RPDO1 + node, 255, c.rpdo1_layout(mode)),
            (c.TPDO1_COMMUNICATION, c.TPDO1_MAPPING, c.COB_TPDO1 + node, 1, c.TPDO1_LAYOUT),
            (c.TPDO2_COMMUNICATION, c.TPDO2_MAPPING, c.COB_TPDO2 + node, cfg.tpdo2_every_n_sync, c.TPDO2_LAYOUT),
        )
        for communication, mapping, cob_id, transmission_type, layout in pdos:
            writes += [
                (communication, 1, cob_id | 0x80000000),  # bit 31: PDO not valid while mapping
                (communication, 2, transmission_type),
                (mapping, 0, 0),
                *[(mapping, i, c.mapping_entry(*entry)) for i, entry in enumerate(layout, start=1)],
                (mapping, 0, len(layout)),
                (communication, 1, cob_id),
            ]
        for index, subindex, value in writes:
            self._write_object(j, index, subindex, encode_value(index, subindex, value),
                               max(0.01, deadline - time.monotonic()))
        self._desired[j] = c.PowerState.SWITCH_ON_DISABLED
        self._mode[j] = mode

    def _transmit(self, frames, *, sync: bool) -> None:
        for j, (controlword, target, mode) in enumerate(frames):
            self._send(c.COB_RPDO1 + self.config.joints[j].node, c.pack_rpdo1(controlword, target, mode))
        if sync and not self.config.kernel_sync:
            self._send(c.COB_SYNC, b"")

    def _start_kernel_sync(self) -> None:
        """``kernel_sync``: SYNC every real cycle period from the bus's periodic task.

        Started by the cycle thread's first :meth:`_service` on an open bus
        (again after a reopen), so the first feedback it brings finds the
        heartbeat supervision running, as a SYNC of the cycle thread would."""
        network = self._network
        if network is None:
            return
        try:
            network.sync.start(self._real_period_s())
        except (*_BUS_ERRORS, NotImplementedError) as err:
            raise NotConnectedError(f"cannot start the periodic SYNC: {err}", device=self.device) from err
        self._kernel_sync_running = True

    def _stop_kernel_sync(self) -> None:
        network, self._kernel_sync_running = self._network, False
        if self.config.kernel_sync and network is not None:
            try:
                network.sync.stop()
            except _BUS_ERRORS as err:  # the bus is closed next anyway
                self.log.warning("stopping the periodic SYNC failed", error=repr(err))

    def _service(self, now: float) -> None:
        network = self._network
        if network is not None and network.notifier is not None and network.notifier.exception is not None:
            if not self._bus_failed:
                self._bus_failed = f"receive failed: {network.notifier.exception}"
                self._supervisor_wake.set()
        if now >= self._next_master_heartbeat:
            self._next_master_heartbeat = now + self.config.master_heartbeat_s
            try:
                self._send(c.COB_HEARTBEAT + self.config.master_node_id, bytes([c.HEARTBEAT_OPERATIONAL]))
            except DriverError:
                pass
        timeout = self.config.heartbeat_timeout_s
        with self._lock:
            for j in range(len(self.joint_names)):
                seen = self._heartbeat_seen[j]
                alive = seen is not None and now - seen <= timeout and not self._bus_failed and self._ready[j]
                if alive != self._connected[j]:
                    self._set_connected(j, alive, f"no heartbeat for {timeout:g} s (node {self.config.joints[j].node})"
                                        if not self._bus_failed else f"CAN bus down ({self._bus_failed})")
        if self.config.kernel_sync and not self._kernel_sync_running and self._configured and not self._bus_failed:
            with self._tx_lock:  # not while the supervisor swaps the bus
                self._start_kernel_sync()

    # -------------------------------------------------------------- SDO
    def _node(self, j: int) -> canopen.RemoteNode:
        if self._network is None or self._bus_failed:
            raise NotConnectedError(f"CAN bus down: {self._bus_failed or 'not open'}", device=self.device)
        return self._nodes[j]

    def _sdo_error(self, j: int, what: str, err: Exception) -> DriverError:
        joint = f"joint {self.joint_names[j]} (node {self.config.joints[j].node})"
        if isinstance(err, SdoAbortedError):
            return DeviceFaultError(f"{joint}: SDO {what} aborted: 0x{err.code:08X} {err}", device=self.device)
        if isinstance(err, SdoCommunicationError):
            if "No SDO response" in str(err):
                return DriverTimeoutError(f"{joint}: no SDO response to {what}", device=self.device)
            return ProtocolError(f"{joint}: bad SDO response to {what}: {err}", device=self.device)
        return NotConnectedError(f"{joint}: SDO {what} failed: {err}", device=self.device)

    def _write_object(self, j: int, index: int, subindex: int, data: bytes, timeout_s: float) -> None:
        what = f"write 0x{index:04X}:{subindex:02X}"
        with self._sdo_locks[j]:
            node = self._node(j)
            node.sdo.RESPONSE_TIMEOUT = min(self.config.sdo_timeout_s, timeout_s)
            try:
                node.sdo.download(index, subindex, data)
            except (SdoAbortedError, SdoCommunicationError, *_BUS_ERRORS) as err:
                raise self._sdo_error(j, what, err) from err
            except struct.error as err:  # a reply shorter than its SDO command (canopen unpacks it unchecked)
                raise ProtocolError(f"joint {self.joint_names[j]}: SDO {what}: reply too short: {err}",
                                    device=self.device) from err
            except RuntimeError as err:
                raise NotConnectedError(f"SDO {what}: CAN bus receive failed: {err}", device=self.device) from err

    def _read_object(self, j: int, index: int, subindex: int, timeout_s: float) -> bytes:
        what = f"read 0x{index:04X}:{subindex:02X}"
        with self._sdo_locks[j]:
            node = self._node(j)
            node.sdo.RESPONSE_TIMEOUT = min(self.config.sdo_timeout_s, timeout_s)
            try:
                return node.sdo.upload(index, subindex)
            except (SdoAbortedError, SdoCommunicationError, *_BUS_ERRORS) as err:
                raise self._sdo_error(j, what, err) from err
            except struct.error as err:  # a reply shorter than its SDO command (canopen unpacks it unchecked)
                raise ProtocolError(f"joint {self.joint_names[j]}: SDO {what}: reply too short: {err}",
                                    device=self.device) from err
            except RuntimeError as err:
                raise NotConnectedError(f"SDO {what}: CAN bus receive failed: {err}", device=self.device) from err

    def read_object(self, joint: str, index: int, subindex: int = 0, timeout_s: float = 0.5) -> bytes:
        """SDO upload of any object from one drive (diagnostics, e.g. 0x6041)."""
        (j,) = self._joint_indexes([joint])
        with self._lock:
            self._require_link()
        return self._read_object(j, index, subindex, self._check_timeout(timeout_s))

    # --------------------------------------------------------- supervisor
    def _supervise(self) -> None:
        while not self._supervisor_stop.is_set():
            self._supervisor_wake.wait(self.config.reconnect_interval_s)
            self._supervisor_wake.clear()
            if self._supervisor_stop.is_set():
                return
            try:
                if self._bus_failed:
                    self._reopen()
                elif self._booted:
                    # membership tests only: the Notifier thread adds to the set meanwhile
                    joints = [j for j in range(len(self.joint_names)) if j in self._booted]
                    self.log.warning("drives booted again; configuring", joints=[self.joint_names[j] for j in joints])
                    self._start_drives(joints, reset=False)
            except DriverError as err:
                self.log.warning("servo repair failed; retrying", error=str(err))

    def _reopen(self) -> None:
        self._mark_not_ready(range(len(self.joint_names)))
        with self._tx_lock:  # the cycle thread waits while the bus is swapped
            self._stop_kernel_sync()
            self._close_network()
            self._open_network()
        self.log.warning("CAN bus reopened", url=self.config.url())
        self._start_drives(range(len(self.joint_names)), reset=True)
        self.reconnects += 1
