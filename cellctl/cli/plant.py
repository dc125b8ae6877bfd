"""``cellctl plant``: the cells of a plant as their broker holds them.

``cellctl plant status --broker URL`` lists every cell that publishes to the
broker (its retained ``status``, ``state``, ``counters`` and ``attention``
topics, docs/plant.md): site, cell, online/offline, PackML state and unit
mode, processed / defective / placed items, what needs an operator.
``--json`` writes one JSON object per cell per line (``site``, ``cell``,
``status``, ``state``, ``counters``, ``attention``, ``problems``).

``cellctl plant hash-password`` reads a password on stdin and prints the
``password_hash`` of an ``opcua.users`` entry.
"""

from __future__ import annotations

import sys
from pathlib import Path

import typer
from pydantic import ValidationError
from rich.table import Table

from cellctl.cli.common import console, emit_json

plant_app = typer.Typer(help="The cells of a plant: state, counters and attention from the broker.",
                        no_args_is_help=True)


@plant_app.command("status")
def status(
    broker: str = typer.Option(..., "--broker", help="mqtt://HOST[:PORT] or mqtts://HOST[:PORT]."),
    site: str = typer.Option("+", "--site", help="Only this site (default: every site)."),
    username: str = typer.Option(None, "--username", help="Broker user name."),
    password_file: Path = typer.Option(None, "--password-file", help="File whose first line is the password."),
    ca_file: Path = typer.Option(None, "--ca-file", help="CA certificate of the broker (TLS)."),
    wait_s: float = typer.Option(3.0, "--wait", min=0.2, max=60, help="Seconds to wait for the broker."),
    json_out: bool = typer.Option(False, "--json", help="One JSON object per cell per line."),
) -> None:
    """Every cell's state, counters and attention, from the broker's retained messages."""
    from cellctl.config.loader import format_validation_error
    from cellctl.errors import ConfigError
    from cellctl.plant.settings import BrokerLink, MqttTls
    from cellctl.plant.view import read_plant

    try:
        link = BrokerLink(url=broker, username=username, password_file=password_file,
                          tls=MqttTls(ca_file=ca_file) if ca_file else None)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, "--broker", BrokerLink)) from err
    if site != "+" and ("/" in site or "#" in site or "+" in site or not site):
        raise typer.BadParameter("a site name is one topic level (no '/', '+' or '#')", param_hint="--site")
    cells = read_plant(link, site=site, wait_s=wait_s)
    if json_out:
        for cell in cells:
            emit_json(cell.as_dict())
        return
    table = Table(title=f"{len(cells)} cell(s) on {broker}")
    for column in ("site", "cell", "link", "state", "mode", "processed", "defective", "placed", "attention"):
        table.add_column(column)
    notes = []
    for cell in cells:
        state, counters, attention = cell.state, cell.counters, cell.attention
        table.add_row(cell.site, cell.cell, cell.status, str(state.get("state", "?")), str(state.get("unit_mode", "?")),
                      str(counters.get("processed", "?")), str(counters.get("defective", "?")),
                      str(counters.get("placed", "?")), str(attention.get("count", "?")))
        for entry in attention.get("items") or []:
            if isinstance(entry, dict):
                notes.append(f"{cell.site}/{cell.cell}: {entry.get('what', '')} -> {entry.get('do', '')}")
        notes += [f"{cell.site}/{cell.cell}: {problem}" for problem in cell.problems]
    console.print(table)
    for note in notes:
        console.print(note, soft_wrap=True, markup=False)


@plant_app.command("hash-password")
def hash_password_cmd() -> None:
    """Read a password (first line of stdin) and print its PBKDF2 hash for opcua.users."""
    from cellctl.plant.settings import hash_password

    line = sys.stdin.readline().rstrip("\n")
    if not line:
        raise typer.BadParameter("give the password on stdin (one line)")
    print(hash_password(line))


def link_rows(plant: dict | None) -> list[tuple[str, str]]:
    """The plant link's rows of ``cellctl status`` (the daemon's ``status["plant"]``).

    >>> link_rows({"mqtt": {"connected": False, "broker": "mqtt://b:1883", "topic_root": "cellctl/s/c",
    ...                     "message": "broker mqtt://b:1883 unreachable", "outbox_waiting": 7, "outbox_limit": 100,
    ...                     "in_flight": 0, "last_error": {"message": "broker mqtt://b:1883 unreachable",
    ...                                                    "time": "2026-12-16T18:00:00.000Z"}}, "opcua": None})
    ... # doctest: +NORMALIZE_WHITESPACE
    [('plant mqtt', 'NOT connected to mqtt://b:1883 (cellctl/s/c); outbox 7 waiting of 100, 0 in flight'),
     ('plant mqtt now', 'broker mqtt://b:1883 unreachable'),
     ('plant last error', '2026-12-16T18:00:00.000Z broker mqtt://b:1883 unreachable')]
    """
    if not plant:
        return []
    if plant.get("error"):
        return [("plant link", f"status unreadable: {plant['error']}")]
    rows = []
    mqtt = plant.get("mqtt")
    if mqtt:
        waiting = mqtt.get("outbox_waiting")
        outbox = (f"outbox {waiting} waiting of {mqtt.get('outbox_limit')}" if waiting is not None
                  else "outbox unreadable")
        rows.append(("plant mqtt", f"{'connected' if mqtt.get('connected') else 'NOT connected'} to "
                                   f"{mqtt.get('broker')} ({mqtt.get('topic_root')}); {outbox}, "
                                   f"{mqtt.get('in_flight', 0)} in flight"))
        if mqtt.get("message"):
            rows.append(("plant mqtt now", str(mqtt["message"])))
        last = mqtt.get("last_error")
        if last:
            rows.append(("plant last error", f"{last.get('time')} {last.get('message')}"))
    opcua = plant.get("opcua")
    if opcua:
        rows.append(("plant opc ua", f"{opcua.get('endpoint')}: {opcua.get('problem') or 'serving'}"))
    return rows


def register(app: typer.Typer) -> None:
    app.add_typer(plant_app, name="plant")
