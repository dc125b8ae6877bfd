"""Where the panel listens, and uvicorn.

Localhost by default.  A non-loopback address serves passwords and session
cookies over the network, so it is refused unless TLS is configured
(``tls_cert`` and ``tls_key``; the cookie is then ``Secure``).

>>> parse_listen("127.0.0.1:8080")
('127.0.0.1', 8080)
>>> parse_listen("[::1]:8443")
('::1', 8443)
>>> check_listen("0.0.0.0", None, None)
Traceback (most recent call last):
...
cellctl.errors.InputError: --listen 0.0.0.0: not a loopback address; the panel serves passwords, so it listens on the network only with TLS (--tls-cert and --tls-key)
"""

from __future__ import annotations

import ipaddress
import signal
from pathlib import Path

from cellctl.errors import ConfigError, InputError

#: At SIGTERM the open event streams are told to end; any request still open after this is cancelled (s).
SHUTDOWN_S = 2.0


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[V6]:PORT`` for IPv6) → (host, port)."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise InputError(f"--listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8080")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"--listen {text!r}: the port must be a number from 1 to 65535")
    return host, int(port)


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def check_listen(host: str, tls_cert: Path | None, tls_key: Path | None) -> None:
    """Refuse a network address without TLS, and half a TLS setting."""
    if (tls_cert is None) != (tls_key is None):
        raise InputError("--tls-cert and --tls-key go together")
    for path in (tls_cert, tls_key):
        if path is not None and not Path(path).is_file():
            raise InputError(f"{path}: not found (a PEM file)")
    if not is_loopback(host) and tls_cert is None:
        raise InputError(f"--listen {host}: not a loopback address; the panel serves passwords, so it listens on "
                         "the network only with TLS (--tls-cert and --tls-key)")


def serve(listen: str, socket: Path, *, tls_cert: Path | None = None, tls_key: Path | None = None,
          pam_service: str = "login") -> None:
    """Run the panel until SIGTERM/SIGINT, then return (exit code 0)."""
    host, port = parse_listen(listen)
    check_listen(host, tls_cert, tls_key)
    try:
        import pam  # noqa: F401  (python-pam, for PamAuthenticator)
        import uvicorn

        from cellctl.hmi.app import create_app  # starlette
    except ImportError as err:  # the hmi extra
        raise ConfigError(f"cellctl hmi: needs {err.name or 'its libraries'} (pip install 'cellctl[hmi]')") from err
    from cellctl.hmi.auth import PamAuthenticator

    app = create_app(socket, PamAuthenticator(pam_service), secure_cookie=tls_cert is not None)
    config = uvicorn.Config(app, host=host, port=port, log_level="warning", access_log=False,
                            ssl_certfile=str(tls_cert) if tls_cert else None,
                            ssl_keyfile=str(tls_key) if tls_key else None, lifespan="on",
                            timeout_graceful_shutdown=SHUTDOWN_S)
    # uvicorn shuts down gracefully on SIGTERM/SIGINT, then raises the signal again under the
    # handlers it found: no-op ones make that graceful end exit 0, like the daemon's.
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: None)
    server = uvicorn.Server(config)
    stop = server.handle_exit

    def handle_exit(sig, frame) -> None:
        app.state.hub.end_streams_threadsafe()
        stop(sig, frame)

    server.handle_exit = handle_exit  # type: ignore[method-assign]  # capture_signals installs it at run()
    server.run()
