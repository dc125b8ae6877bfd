"""The shared Modbus link: URL parsing and the error translation that no simulator produces."""

from __future__ import annotations

import socket
import time

import pytest

from drivers.errors import DriverConfigError, DriverTimeoutError, NotConnectedError
from drivers.modbus_transport import ModbusTransport, exception_text, parse_url


@pytest.mark.parametrize(
    ("url", "message"),
    [
        ("tcp://host:99999", "not a valid URL"),
        ("rtu://", "no serial port"),
        ("rtu:///dev/ttyS0?speed=9600", "unknown serial option(s) speed"),
        ("rtu:///dev/ttyS0?stopbits=3", "stopbits 3 is not possible"),
    ],
)
def test_bad_urls_are_config_errors(url, message):
    with pytest.raises(DriverConfigError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_url(url)


def test_every_standard_exception_code_has_a_name():
    assert [exception_text(c).split("(")[1][:-1] != "unknown code" for c in (1, 2, 3, 4, 5, 6, 8, 10, 11)] == [True] * 9


def test_a_refused_connection_is_not_connected_and_fast():
    with socket.socket() as probe:  # a port that nobody listens on
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    link = ModbusTransport(f"tcp://127.0.0.1:{port}", timeout_s=0.2, retries=2, name="probe")
    t0 = time.monotonic()
    with pytest.raises(NotConnectedError, match=f"probe: read coils 0..0: cannot connect to tcp://127.0.0.1:{port}"):
        link.read_coils(0, 1)
    assert time.monotonic() - t0 < 0.5
    link.close()


def test_a_silent_peer_times_out_within_timeout_times_attempts():
    with socket.socket() as server:  # accepts the connection, never answers
        server.bind(("127.0.0.1", 0))
        server.listen()
        link = ModbusTransport(f"tcp://127.0.0.1:{server.getsockname()[1]}", timeout_s=0.15, retries=1, name="mute")
        t0 = time.monotonic()
        with pytest.raises(DriverTimeoutError, match="no answer from device 1 at tcp://127.0.0.1"):
            link.read_holding_registers(0, 2)
        assert 0.25 <= time.monotonic() - t0 < 0.3 + 0.2
        link.close()


def test_the_caller_deadline_cuts_the_attempts():
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        link = ModbusTransport(f"tcp://127.0.0.1:{server.getsockname()[1]}", timeout_s=1.0, retries=3, name="mute")
        t0 = time.monotonic()
        with pytest.raises(DriverTimeoutError):
            link.read_input_registers(0, 1, deadline=time.monotonic() + 0.2)
        assert time.monotonic() - t0 < 0.2 + 0.15
        link.close()


def test_write_values_outside_16_bits_are_refused_before_sending():
    link = ModbusTransport("tcp://127.0.0.1:1", name="x")
    with pytest.raises(ValueError, match="register value 70000 outside 0..65535"):
        link.write_registers(0, [70000])
    link.close()


# -- a peer that answers every request with random bytes (TCP and a pty) ---------------------

import os  # noqa: E402
import threading  # noqa: E402
import tty  # noqa: E402

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from drivers.errors import DriverError  # noqa: E402


class GarbagePeer:
    """Answers each chunk it receives with the next queued bytes; a thread, joined by close()."""

    def __init__(self, kind: str) -> None:
        self.reply = b""
        self._stop = threading.Event()
        if kind == "tcp":
            self._listener = socket.socket()
            self._listener.bind(("127.0.0.1", 0))
            self._listener.listen()
            self._listener.settimeout(0.05)
            self.url = f"tcp://127.0.0.1:{self._listener.getsockname()[1]}"
            self._master = self._slave = None
        else:
            self._listener = None
            self._master, self._slave = os.openpty()
            tty.setraw(self._slave)
            os.set_blocking(self._master, False)
            self.url = f"rtu://{os.ttyname(self._slave)}?baudrate=115200"
        self._thread = threading.Thread(target=self._run, name="cellctl-test-garbage-peer", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        import select

        conns = []
        while not self._stop.is_set():
            fds = [c for c in conns] + ([self._listener] if self._listener else [self._master])
            ready, _, _ = select.select(fds, [], [], 0.02)
            for r in ready:
                if r is self._listener:
                    conn, _ = self._listener.accept()
                    conns.append(conn)
                elif r is self._master:
                    try:
                        if os.read(self._master, 512):
                            os.write(self._master, self.reply)
                    except OSError:
                        pass
                else:
                    try:
                        data = r.recv(512)
                    except OSError:
                        data = b""
                    if not data:
                        conns.remove(r)
                        r.close()
                    else:
                        r.sendall(self.reply)
        for c in conns:
            c.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        if self._listener is not None:
            self._listener.close()
        for fd in (self._slave, self._master):
            if fd is not None:
                os.close(fd)


@pytest.mark.parametrize("kind", ["tcp", "rtu"])
def test_random_bytes_off_the_wire_are_always_a_driver_error(kind):
    peer = GarbagePeer(kind)
    link = ModbusTransport(peer.url, timeout_s=0.05, retries=0, name="fuzz")
    outcomes: set[str] = set()

    @settings(max_examples=15, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)
    @given(st.binary(min_size=1, max_size=40))
    def one_reply(reply: bytes) -> None:
        peer.reply = reply
        t0 = time.monotonic()
        try:
            values = link.read_holding_registers(0, 2)
        except DriverError as err:  # ProtocolError, DriverTimeoutError or DeviceFaultError
            outcomes.add(type(err).__name__)
        else:  # only a well-formed answer may come back, with the asked count
            assert len(values) == 2 and all(0 <= v <= 0xFFFF for v in values)
        assert time.monotonic() - t0 < 0.05 + 0.15

    try:
        one_reply()
    finally:
        link.close()
        peer.close()
    assert "ProtocolError" in outcomes
