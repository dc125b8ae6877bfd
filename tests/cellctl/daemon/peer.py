"""A raw control-API peer that runs as another user (stdlib only):
``python peer.py MODE USER ARGS…``.

Starts as root, imports everything it needs, then drops to USER's uid, gid
and groups for good (like ``as_user.py``), so that to the daemon's
SO_PEERCRED it is USER.

- ``hold USER SOCKET…``: on each socket, open connections (each sends one
  ``status`` and reads its reply, so it is not idle) until the daemon refuses
  one or 200 are open; print ``{"held": {socket: n}, "refusals": {socket: reason}}``
  and keep them open until stdin closes.
- ``estop USER SOCKET STOP_SOCKET``: send ``{"cmd": "estop"}`` the way the CLI
  does (control socket, then the stop socket when the first cannot take it)
  and print ``{"seconds", "via", "reply"}``, the time from the first
  ``connect()`` to the reply.
- ``serve USER SOCKET``: listen on SOCKET (an impostor), print ``listening``,
  answer every line with an accepted reply until stdin closes.
"""

from __future__ import annotations

import json
import os
import pwd
import select
import socket
import sys
import time


def drop_to(user: str) -> None:
    entry = pwd.getpwnam(user)
    os.setgroups(os.getgrouplist(user, entry.pw_gid))
    os.setgid(entry.pw_gid)
    os.setuid(entry.pw_uid)
    assert os.getuid() == os.geteuid() == entry.pw_uid != 0


def ask(sock: socket.socket, line: bytes) -> dict:
    """Send one request line on ``sock`` and read its one-line reply."""
    sock.sendall(line)
    data = b""
    while not data.endswith(b"\n"):
        chunk = sock.recv(65536)
        if not chunk:
            break
        data += chunk
    return json.loads(data) if data else {"ok": False, "error": "closed without a reply"}


def request(path: str, line: bytes, timeout_s: float = 2.0) -> tuple[socket.socket, dict]:
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    sock.settimeout(timeout_s)
    sock.connect(path)
    return sock, ask(sock, line)


def hold(paths: list[str]) -> None:
    held: dict[str, list[socket.socket]] = {}
    refusals: dict[str, str] = {}
    for path in paths:
        held[path] = []
        for _ in range(200):
            try:
                sock, reply = request(path, b'{"cmd": "status"}\n')
            except OSError as err:
                refusals[path] = f"connect: {err}"
                break
            if not reply.get("ok"):
                refusals[path] = reply.get("error", "?")
                sock.close()
                break
            held[path].append(sock)
    print(json.dumps({"held": {p: len(s) for p, s in held.items()}, "refusals": refusals}), flush=True)
    sys.stdin.read()


def estop(control: str, stop: str) -> None:
    started = time.monotonic()
    via, reply = control, {}
    try:
        sock, reply = request(control, b'{"cmd": "estop"}\n')
        sock.close()
    except OSError as err:
        reply = {"ok": False, "error": f"connect: {err}"}
    if not reply.get("ok") and reply.get("code") not in ("denied",):
        via = stop
        try:
            sock, reply = request(stop, b'{"cmd": "estop"}\n')
            sock.close()
        except OSError as err:
            reply = {"ok": False, "error": f"connect: {err}"}
    print(json.dumps({"seconds": time.monotonic() - started, "via": via, "reply": reply}), flush=True)


def serve(path: str) -> None:
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    os.chmod(path, 0o666)
    listener.listen(8)
    print("listening", flush=True)
    while True:
        ready, _, _ = select.select([listener, sys.stdin], [], [], 0.2)
        if sys.stdin in ready:
            return
        if listener in ready:
            conn, _ = listener.accept()
            with conn:
                conn.settimeout(2.0)
                try:
                    if conn.recv(65536):
                        conn.sendall(b'{"ok": true, "serial": 1, "accepted": true}\n')
                        conn.recv(65536)
                        conn.sendall(b'{"ok": true, "outcome": "done", "state": "Aborted"}\n')
                except OSError:
                    pass


def main() -> None:
    mode, user, args = sys.argv[1], sys.argv[2], sys.argv[3:]
    drop_to(user)
    if mode == "hold":
        hold(args)
    elif mode == "estop":
        estop(args[0], args[1])
    elif mode == "serve":
        serve(args[0])
    else:
        raise SystemExit(f"unknown mode {mode}")


if __name__ == "__main__":
    main()
