"""Resource limits of the control API on the real daemon: connection caps,
the first-request timeout, the stop socket, oversized lines in the audit log."""

from __future__ import annotations

import json
import socket
import time

import pytest

from cellctl.daemon.client import stop_socket_path
from cellctl.daemon.server import FIRST_REQUEST_TIMEOUT_S, ROOT_CONNECTIONS
from tests.cellctl.daemon.peer import ask


def _connect(path) -> socket.socket:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(5.0)
    sock.connect(str(path))
    return sock


@pytest.fixture
def limits_daemon(shared_daemon):
    return shared_daemon


def test_a_connection_that_sends_nothing_is_closed_soon(limits_daemon):
    sock = _connect(limits_daemon.socket_path)
    try:
        sock.settimeout(FIRST_REQUEST_TIMEOUT_S + 3.0)
        started = time.monotonic()
        assert sock.recv(100) == b""  # closed by the daemon, no reply
        assert time.monotonic() - started < FIRST_REQUEST_TIMEOUT_S + 2.0
    finally:
        sock.close()


def test_one_user_cannot_take_every_slot_and_the_stop_socket_still_stops(limits_daemon):
    held = []
    try:
        for _ in range(ROOT_CONNECTIONS):
            sock = _connect(limits_daemon.socket_path)
            assert ask(sock, b'{"cmd": "status"}\n')["ok"]
            held.append(sock)
        extra = _connect(limits_daemon.socket_path)
        reply = ask(extra, b'{"cmd": "status"}\n')
        extra.close()
        assert reply["code"] == "unavailable"
        assert f"too many connections from root (limit {ROOT_CONNECTIONS} for root)" in reply["error"]
        stop = _connect(stop_socket_path(limits_daemon.socket_path))
        try:
            assert ask(stop, b'{"cmd": "estop"}\n')["ok"]
            refused = ask(stop, b'{"cmd": "reset"}\n')
        finally:
            stop.close()
        assert refused["code"] == "invalid" and "takes only abort, estop, jog_stop, stop, wait" in refused["error"]
    finally:
        for sock in held:
            sock.close()
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:  # the slots come back once the daemon sees the closes
        sock = _connect(limits_daemon.socket_path)
        reply = ask(sock, b'{"cmd": "status"}\n')
        sock.close()
        if reply["ok"]:
            break
        time.sleep(0.1)
    assert reply["ok"], reply


def test_an_oversized_line_is_audited_with_its_true_size(limits_daemon):
    size = 3 * 1024 * 1024
    sock = _connect(limits_daemon.socket_path)
    try:
        sock.sendall(b"z" * size)
        first = json.loads(sock.makefile("rb").readline())
        sock.sendall(b'\n{"cmd": "status"}\n')
        assert first["code"] == "too_large"
    finally:
        sock.close()
    deadline = time.monotonic() + 5.0
    while True:
        entries = [json.loads(line) for line in limits_daemon.audit_path.read_text().splitlines()]
        big = [e for e in entries if e.get("code") == "too_large" and e["command"].get("raw", "").startswith("zzz")]
        if big or time.monotonic() > deadline:
            break
        time.sleep(0.1)
    assert big, "no audit entry for the oversized line"
    assert big[-1]["command"]["bytes"] == size and len(big[-1]["command"]["raw"]) <= 200
