"""``cellctl hmi``: the operator panel, a web page served beside the cell (docs/hmi.md)."""

from __future__ import annotations

from pathlib import Path

import typer

from cellctl.cli.ops import SocketOption
from cellctl.daemon.client import socket_path


def hmi(
    listen: str = typer.Option("127.0.0.1:8080", "--listen", metavar="HOST:PORT",
                               help="Address to serve the panel on (loopback unless TLS is given)."),
    socket: str = SocketOption,
    tls_cert: Path = typer.Option(None, "--tls-cert", metavar="<pem>", help="TLS certificate (with --tls-key)."),
    tls_key: Path = typer.Option(None, "--tls-key", metavar="<pem>", help="TLS private key (with --tls-cert)."),
    pam_service: str = typer.Option("login", "--pam-service", help="PAM service that checks the logins."),
) -> None:
    """Serve the operator panel: the overview without login, actions for logged-in users (PAM).

    A client of the daemon's control socket like the CLI; the daemon checks every action against the user's own groups (the panel runs in group cellctl-hmi). Exit 0 after SIGTERM/SIGINT; docs/hmi.md.
    """  # noqa: E501  (one line: rich keeps the docstring's line breaks)
    from cellctl.hmi.server import serve

    serve(listen, socket_path(socket), tls_cert=tls_cert, tls_key=tls_key, pam_service=pam_service)


def register(app: typer.Typer) -> None:
    app.command("hmi")(hmi)
