"""``cellctl teach NAME``: store the arm's current posture under NAME.

The daemon writes it into the site file beside the cell configuration
(``site.yaml``, :mod:`cellctl.config.taught`), which it reads at start-up;
homing ends at the ``home`` posture.  Maintenance or Manual mode, every joint
homed, group ``cellctl-maint``; the audit log keeps the old and the new value.
"""

from __future__ import annotations

import re

import typer

from cellctl.cli.common import console, emit_json
from cellctl.cli.ops import JsonOption, SocketOption
from cellctl.config.taught import POSTURE_PATTERN
from cellctl.daemon.client import ControlClient, socket_path
from cellctl.errors import InputError


def teach(
    name: str = typer.Argument(..., metavar="NAME", help="Posture name: home, observation, …"),
    json_out: bool = JsonOption,
    socket: str = SocketOption,
) -> None:
    """Store the arm's current posture as NAME in the site file the daemon reads (Maintenance or Manual)."""
    if not re.fullmatch(POSTURE_PATTERN, name):
        raise InputError(f"teach: {name!r} is not a posture name (a letter, then letters, digits, _ . -; at most 64)")
    with ControlClient(socket_path(socket)) as client:
        reply = client.call({"cmd": "teach", "name": name})
    taught = reply.get("taught") or {}
    if json_out:
        emit_json({"serial": reply.get("serial"), "outcome": "done", **taught})
        return
    new = taught.get("new") or {}
    old = taught.get("old")
    console.print(f"Taught {name}: " + "  ".join(f"{j} {v:+.2f}" for j, v in new.items()) + " deg", markup=False)
    console.print(f"  in {taught.get('site_file')}"
                  + (" (replaces " + "  ".join(f"{j} {v:+.2f}" for j, v in old.items()) + " deg)" if old else
                     " (new posture)"), markup=False)


def register(app: typer.Typer) -> None:
    app.command("teach")(teach)
