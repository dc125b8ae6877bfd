"""``cellctl home``: homing through the daemon, with progress per joint.

The daemon's ``status`` gives each joint's homing step in words
(``homing_joints``: waiting, searching the home switch, referenced, moving to
the home posture, at the home posture, failed) and the longest the sequence
may take (``homing_timeout_s``, from the configuration: each group's home
timeout and its move to the home posture), which is the default ``--timeout``.
Progress is a rich table on stderr (one line per joint on a terminal, a line
per change otherwise); the result line and ``--json`` go to stdout as for
every other command.  Exit code 0 only when homing ended and every joint of
it is in the home posture.
"""

from __future__ import annotations

import time
from typing import Any

from cellctl.cli.common import console, emit_json, err_console
from cellctl.daemon.client import CommandFailedError, ControlClient, socket_path

# How often the CLI asks for the joints' progress (s).
POLL_S = 0.5
# Used when the daemon does not say how long homing may take (an older daemon).
FALLBACK_TIMEOUT_S = 300.0


def _table(joints: dict[str, str], what: str, elapsed_s: float):
    from rich.table import Table

    table = Table(title=f"{what}: {elapsed_s:.0f} s", title_justify="left", box=None)
    table.add_column("joint")
    table.add_column("step")
    for name, step in joints.items():
        colour = {"at the home posture": "green", "failed": "red", "aborted": "red"}.get(step, "yellow")
        table.add_row(name, f"[{colour}]{step}[/]")
    return table


def home(joint: str | None, socket: str | None, *, timeout_s: float | None, json_out: bool) -> None:
    """Start homing (one joint or all), show each joint's step until it ends; raise
    CommandFailedError (exit 1) unless it ended done."""
    what = f"Home {joint or 'all'}"
    with ControlClient(socket_path(socket)) as client:
        before = client.call({"cmd": "status"})["status"]
        limit_s = timeout_s or float(before.get("homing_timeout_s") or FALLBACK_TIMEOUT_S)
        serial = int(client.call({"cmd": "home", "joint": joint})["serial"])
        started = time.monotonic()
        result = _follow(client, serial, what, started, limit_s, live=err_console.is_terminal and not json_out)
    if json_out:
        emit_json(result)
    else:
        state = f", state {result['state']}" if "state" in result else ""
        console.print(f"{what}: serial {serial} {result['outcome']}{state} after {time.monotonic() - started:.0f} s")
    if result["outcome"] != "done":
        raise CommandFailedError(f"{what} (serial {serial}) {result['outcome']}: {result.get('reason', '')}".rstrip(": "))


def _follow(client: ControlClient, serial: int, what: str, started: float, limit_s: float, *,
            live: bool) -> dict[str, Any]:
    from rich.live import Live

    joints: dict[str, str] = {}
    printed: dict[str, str] = {}

    def refresh(display: Any = None) -> None:
        nonlocal joints
        status = client.call({"cmd": "status"})["status"]
        joints = dict(status.get("homing_joints") or {})
        if display is not None:
            display.update(_table(joints, what, time.monotonic() - started))
            return
        for name, step in joints.items():  # a log: one line per change
            if printed.get(name) != step:
                err_console.print(f"{what}: {name} {step}")
                printed[name] = step

    def poll(display: Any = None) -> dict[str, Any]:
        while True:
            left = limit_s - (time.monotonic() - started)
            result = client.wait(serial, max(0.05, min(POLL_S, left)))
            refresh(display)
            if result["outcome"] != "timeout" or left <= POLL_S:
                if result["outcome"] == "timeout":
                    result = client.wait(serial, 0.05)  # the daemon's words for what still runs
                return result

    if not live:
        return poll()
    with Live(_table({}, what, 0.0), console=err_console, refresh_per_second=4, transient=False) as display:
        return poll(display)
