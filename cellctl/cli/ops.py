"""Operator commands that talk to the running daemon over its control socket.

``cellctl status [--watch] [--json]`` (the state, what needs the operator's
attention, the cycle's count and last error), the PackML commands (``start``,
``stop``, ``hold``, ``unhold``, ``suspend``, ``unsuspend``, ``reset``,
``abort``, ``clear``), ``mode``, ``home``, ``jog joint|cart|stop``, ``estop``,
``io [--force NAME=0|1]``, ``resolve ITEM``, ``boxes exchange`` and ``logs``.  Each takes ``--socket PATH``
(default ``$CELLCTL_SOCKET`` or ``/run/cellctl/control.sock``).

A command that changes the machine prints its serial and, unless
``--no-wait``, waits up to ``--timeout S`` for its completion (the state the
command leads to).  Exit codes (:data:`cellctl.cli.common.EXIT_CODES`): 0 done;
1 refused by the machine or not completed (a jog that did not move, a jog the
deadman stopped); 2 bad argument or request; 3 no daemon; 4 access denied.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape
from rich.table import Table

from cellctl.cli.common import console, emit_json, err_console
from cellctl.daemon.client import (
    CommandFailedError,
    ControlClient,
    DaemonUnavailableError,
    socket_path,
    stop_socket_path,
)
from cellctl.daemon.protocol import ITEM_PATTERN, MAX_JOG_SPEED_DEG_S, MAX_JOG_STEP_DEG, MAX_JOG_STEP_MM, MAX_NOTE_CHARS
from cellctl.errors import InputError

# Escaped: typer renders help as rich markup, which would take "[env …]" for a style tag.
SOCKET_HELP = escape("Control socket [env CELLCTL_SOCKET; default /run/cellctl/control.sock].")
SocketOption = typer.Option(None, "--socket", help=SOCKET_HELP)
JsonOption = typer.Option(False, "--json", help="Print the result as JSON.")
TimeoutOption = typer.Option(10.0, "--timeout", min=0.1, max=600.0, help="Seconds to wait for completion.")
NoWaitOption = typer.Option(False, "--no-wait", help="Return once the command is accepted.")

PACKML_HELP = {
    "start": "Start production (Idle → Starting → Execute).",
    "stop": "Stop under control (→ Stopping → Stopped).",
    "hold": "Hold the cycle (→ Holding → Held).",
    "unhold": "Resume a held cycle (Held → Unholding → Execute).",
    "suspend": "Suspend (→ Suspending → Suspended).",
    "unsuspend": "Resume a suspended cycle (→ Unsuspending → Execute).",
    "reset": "Reset (Stopped/Complete → Resetting → Idle).",
    "abort": "Abort (→ Aborting → Aborted).",
    "clear": "Clear after an abort (Aborted → Clearing → Stopped).",
}


def _send(request: dict[str, Any], socket: str | None, *, json_out: bool, timeout_s: float,
          no_wait: bool, what: str) -> None:
    with ControlClient(socket_path(socket)) as client:
        reply = client.call(request)
        serial = reply.get("serial")
        if no_wait or serial is None:
            result = {"serial": serial, "outcome": "accepted"}
        else:
            result = client.wait(int(serial), timeout_s)
            result.pop("ok", None)
    if json_out:
        emit_json(result)
    else:
        state = f", state {result['state']}" if "state" in result else ""
        console.print(f"{what}: serial {serial} {result['outcome']}{state}")
    if result["outcome"] not in ("done", "accepted"):
        raise CommandFailedError(f"{what} (serial {serial}) {result['outcome']}: {result.get('reason', '')}".rstrip(": "))


def _status_table(status: dict[str, Any]) -> Table:
    table = Table(show_header=False, box=None)
    table.add_row("state", f"{status['state']} ({status['state_current']})")
    table.add_row("unit mode", status["unit_mode"])
    table.add_row("in state", f"{status['in_state_s']:.1f} s")
    table.add_row("valid commands", ", ".join(status["valid_commands"]) or "none")
    table.add_row("devices", "none (dry run)" if status.get("dry_run") else ", ".join(status.get("devices", [])))
    homed = status.get("homed") or {}
    if homed:
        names = [j for j, h in homed.items() if h]
        table.add_row("homed", "all" if len(names) == len(homed) else ", ".join(names) or "none")
    joints = status.get("joints_deg") or {}
    if joints:
        table.add_row("joints (deg)", "  ".join(f"{name} {_signed(deg)}" for name, deg in joints.items()))
    pose = status.get("tool_pose")
    if pose:
        where = (f"x {pose['x_mm']:.1f}  y {pose['y_mm']:.1f}  z {pose['z_mm']:.1f} mm  "
                 f"roll {pose['roll_deg']:.1f}  pitch {pose['pitch_deg']:.1f}  yaw {pose['yaw_deg']:.1f} deg")
        if homed and not all(homed.values()):
            where += "  (not every joint homed: not referenced)"
        table.add_row("tool (pad centre)", where)
    if "drives_enabled" in status:
        table.add_row("drives", "enabled" if status["drives_enabled"] else "not enabled (`cellctl reset` enables them)")
    if status.get("motion"):
        table.add_row("motion", f"{status['motion']}: {status.get('motion_detail', '')}".rstrip(": "))
    if status.get("motion_error"):
        table.add_row("motion error", escape(str(status["motion_error"])))
    inputs = status.get("inputs")
    if inputs:
        table.add_row("inputs", _inputs_text(inputs))
    elif status.get("io_error"):
        table.add_row("inputs", f"unreadable: {escape(str(status['io_error']))}")
    cycle = status.get("cycle")
    if cycle:
        table.add_row("cycle item", f"{cycle['item']} (step {cycle.get('step') or '?'})" if cycle.get("item") else "none")
        table.add_row("items done", str(cycle.get("items_done", 0)))
        table.add_row("last cycle error", escape(str(cycle.get("last_error") or "none")))
        boxes = cycle.get("boxes")
        if boxes:
            free = boxes.get("free") or []
            table.add_row("boxes", f"set {boxes.get('box_set')}: {len(free)} of {boxes.get('total')} free"
                          + (f" (next {free[0]})" if free else ""))
    from cellctl.cli.plant import link_rows  # MQTT and OPC UA, when the daemon runs a plant link

    for name, text in link_rows(status.get("plant")):
        table.add_row(name, escape(text))
    return table


def _signed(value: float) -> str:
    """``+1.25``; a value that rounds to zero is ``+0.00``, never ``-0.00``."""
    return f"{round(float(value), 2) + 0.0:+.2f}"


def _inputs_text(inputs: dict[str, Any]) -> str:
    """The safety and supply inputs in words (1 = healthy / closed / pressure OK / vacuum)."""
    vacuum = [str(pad) for pad, on in enumerate(inputs.get("vacuum") or [], start=1) if on]
    return ", ".join([
        "E-stop chain " + ("closed" if inputs.get("estop_healthy") else "OPEN"),
        "door " + ("closed" if inputs.get("door_closed") else "OPEN"),
        "air pressure " + ("ok" if inputs.get("air_pressure_ok") else "LOW"),
        "vacuum " + (f"on pad(s) {', '.join(vacuum)}" if vacuum else "none"),
    ])


def _print_status(status: dict[str, Any]) -> None:
    """The state table, then what needs the operator (each finding's what, and under it what to do)."""
    console.print(_status_table(status))
    for line in _attention_lines(status):
        console.print(line)


def _attention_lines(status: dict[str, Any]) -> list[str]:
    findings = status.get("attention")
    if findings is None:
        return []
    if not findings:
        return ["", "Nothing needs your attention."]
    lines = [""]
    for finding in findings:
        lines.append(f"[bold yellow]{escape(str(finding.get('what', '')))}[/]")
        lines.append(f"  {escape(str(finding.get('do', '')))}")
    return lines


def status(
    watch: bool = typer.Option(False, "--watch", help="Refresh until Ctrl-C."),
    interval_s: float = typer.Option(1.0, "--interval", min=0.1, max=60.0, help="Refresh period with --watch, s."),
    json_out: bool = JsonOption,
    socket: str = SocketOption,
) -> None:
    """Show the PackML state, unit mode, joints (deg), tool pose, homed, inputs, the cycle's item
    and step, and what needs your attention; --watch refreshes in place (Ctrl-C ends it)."""
    with ControlClient(socket_path(socket)) as client:
        if watch and not json_out:
            _watch(client, interval_s)
            return
        while True:
            snapshot = client.call({"cmd": "status"})["status"]
            if json_out:
                emit_json(snapshot)
            else:
                _print_status(snapshot)
            if not watch:
                return
            time.sleep(interval_s)


def _watch(client: ControlClient, interval_s: float) -> None:
    """``status --watch``: one live screen (rich Live), redrawn every ``interval_s``."""
    from rich.console import Group
    from rich.live import Live

    def screen() -> Group:
        snapshot = client.call({"cmd": "status"})["status"]
        stamp = time.strftime("%H:%M:%S")
        return Group(f"cellctl status --watch  {stamp}  (every {interval_s:g} s, Ctrl-C ends)",
                     _status_table(snapshot), *_attention_lines(snapshot))

    try:
        with Live(screen(), console=console, auto_refresh=False, screen=False) as live:
            while True:
                time.sleep(interval_s)
                live.update(screen(), refresh=True)
    except KeyboardInterrupt:
        return


def _packml(name: str):
    def command(
        json_out: bool = JsonOption,
        timeout_s: float = TimeoutOption,
        no_wait: bool = NoWaitOption,
        socket: str = SocketOption,
    ) -> None:
        _send({"cmd": name}, socket, json_out=json_out, timeout_s=timeout_s, no_wait=no_wait, what=name.capitalize())

    command.__doc__ = PACKML_HELP[name]
    return command


def mode(
    unit_mode: str = typer.Argument(..., metavar="production|maintenance|manual", help="The unit mode."),
    json_out: bool = JsonOption,
    socket: str = SocketOption,
) -> None:
    """Change the unit mode (only in Stopped, Idle or Aborted)."""
    value = unit_mode.strip().lower()
    if value not in ("production", "maintenance", "manual"):
        raise InputError(f"mode: {unit_mode!r} is not one of production, maintenance, manual")
    _send({"cmd": "mode", "mode": value}, socket, json_out=json_out, timeout_s=5.0, no_wait=False, what=f"Mode {value}")


def home(
    joint: str = typer.Option(None, "--joint", help="Home one joint (S1 … W2)."),
    all_joints: bool = typer.Option(False, "--all", help="Home every joint in sequence."),
    json_out: bool = JsonOption,
    timeout_s: float = typer.Option(None, "--timeout", min=0.1, max=900.0,
                                    help="Seconds to wait (default: the longest homing the configuration allows)."),
    socket: str = SocketOption,
) -> None:
    """Home one joint or all (Maintenance or Manual mode), showing each joint's step; the arm ends in the home posture."""
    if bool(joint) == all_joints:
        raise InputError("home: give exactly one of --joint NAME and --all")
    from cellctl.cli import homing

    homing.home(joint, socket, timeout_s=timeout_s, json_out=json_out)


jog_app = typer.Typer(help="Jog the arm (Maintenance or Manual mode).", no_args_is_help=True)
# Negative steps ("-5") are values, not options.
_NEGATIVE_OK = {"ignore_unknown_options": True}


def _number(text: str, name: str, limit: float | None = None, unit: str = "", what: str = "jog") -> float:
    """One finite number; with ``limit``: within ±limit (the control API's bound, in its unit)."""
    from cellctl.cli.common import parse_floats

    try:
        value = parse_floats(text, 1, name)[0]
    except typer.BadParameter as err:
        raise InputError(str(err.message)) from None
    if limit is not None and not abs(value) <= limit:
        raise InputError(f"{what}: {name} must be within ±{limit:g} {unit}, got {value:g}".rstrip())
    return value


# Continuous jogs: one keep-alive request per period (the deadman stops the arm 200 ms after the last).
KEEPALIVE_PERIOD_S = 0.1
DEFAULT_JOG_FOR_S = 1.0
MAX_JOG_FOR_S = 30.0


@jog_app.command("joint", context_settings=_NEGATIVE_OK)
def jog_joint(
    name: str = typer.Argument(..., help="Joint name, S1 … W2."),
    step_deg: str = typer.Argument(None, metavar="STEP_DEG", help="Incremental step in degrees."),
    continuous: str = typer.Option(None, "--continuous", metavar="SPEED", help="Continuous jog at SPEED deg/s."),
    for_s: str = typer.Option(None, "--for", metavar="SECONDS",
                              help=f"With --continuous: jog this long (default {DEFAULT_JOG_FOR_S:g}, "
                                   f"at most {MAX_JOG_FOR_S:g} s); Ctrl-C stops at once."),
    json_out: bool = JsonOption,
    socket: str = SocketOption,
) -> None:
    """Jog one joint by STEP_DEG, or continuously at --continuous SPEED deg/s for --for SECONDS."""
    if (step_deg is None) == (continuous is None):
        raise InputError("jog joint: give exactly one of STEP_DEG and --continuous SPEED")
    if step_deg is not None:
        if for_s is not None:
            raise InputError("jog joint: --for goes with --continuous SPEED, not with STEP_DEG")
        step = _number(step_deg, "STEP_DEG", MAX_JOG_STEP_DEG, "deg", "jog joint")
        request: dict[str, Any] = {"cmd": "jog_joint", "joint": name, "step_deg": step}
        _send(request, socket, json_out=json_out, timeout_s=60.0, no_wait=False, what=f"Jog {name}")
        if not json_out:  # where it ended, in the operator's unit
            with ControlClient(socket_path(socket)) as client:
                deg = _joint_deg(client, name)
            if deg is not None:
                console.print(f"{name} at {_signed(deg)} deg", markup=False)
        return
    speed = _number(continuous, "--continuous", MAX_JOG_SPEED_DEG_S, "deg/s", "jog joint")
    if speed == 0:
        raise InputError("jog joint: --continuous SPEED must not be 0")
    seconds = DEFAULT_JOG_FOR_S if for_s is None else _number(for_s, "--for")
    if not 0 < seconds <= MAX_JOG_FOR_S:
        raise InputError(f"jog joint: --for must be in (0, {MAX_JOG_FOR_S:g}] s, got {for_s}")
    _jog_continuous(name, speed, seconds, socket, json_out)


def _jog_continuous(name: str, speed: float, seconds: float, socket: str | None, json_out: bool) -> None:
    """Send the speed request every KEEPALIVE_PERIOD_S for ``seconds``, then jog_stop (also on Ctrl-C or a refusal)."""
    request = {"cmd": "jog_joint", "joint": name, "speed_deg_s": speed}
    keepalives, interrupted, detail, number = 0, False, "", None
    with ControlClient(socket_path(socket)) as client:
        start_deg = _joint_deg(client, name)
        started = time.monotonic()
        try:
            next_due = started
            while True:
                client.call(request)  # refused (mode, state, a limit, another motion): SupervisorError, exit 1
                keepalives += 1
                if keepalives == 1:
                    first = client.call({"cmd": "status"})["status"]
                    detail = first.get("motion_detail", "")
                    number = (first.get("jog") or {}).get("number")
                next_due += KEEPALIVE_PERIOD_S
                if next_due - started >= seconds:
                    time.sleep(max(0.0, started + seconds - time.monotonic()))  # within the deadman of the last
                    break
                time.sleep(max(0.0, next_due - time.monotonic()))
        except KeyboardInterrupt:
            interrupted = True
        finally:
            jogged_s = time.monotonic() - started
            # Stop under control at once, whatever ended the loop; after Ctrl-C on a fresh
            # connection (a keep-alive's reply may still be unread on this one).
            if interrupted:
                client.close()
            stop_reply = client.request({"cmd": "jog_stop"}, timeout_s=10.0)
        status = client.call({"cmd": "status"})["status"]
    if not stop_reply.get("ok"):
        raise CommandFailedError(f"jog stop refused: {stop_reply.get('error', '?')}")
    end_deg = (status.get("joints_deg") or {}).get(name)
    moved = None if start_deg is None or end_deg is None else end_deg - start_deg
    jog = status.get("jog") or {}
    failure = _jog_failure(name, moved, number, jog, status.get("motion_error", ""))
    result = {"joint": name, "speed_deg_s": speed, "jogged_s": round(jogged_s, 2), "keepalives": keepalives,
              "interrupted": interrupted, "detail": detail, "moved_deg": None if moved is None else round(moved, 3),
              "ended": jog.get("ended", ""), "limit": jog.get("limit", ""), "outcome": "failed" if failure else "done",
              "motion_error": status.get("motion_error", "")}
    if failure:
        result["reason"] = failure
    if json_out:
        emit_json(result)
    else:
        how = "interrupted (Ctrl-C) after" if interrupted else "for"
        moved_text = "" if moved is None else f", {name} moved {moved:+.2f} deg"
        console.print(f"Jog {name} at {speed:+g} deg/s {how} {jogged_s:.1f} s ({keepalives} keep-alives), "
                      f"stopped{moved_text}", markup=False)
        if "clamped" in detail:
            console.print(detail, markup=False)
        if result["limit"] and not failure:
            console.print(result["limit"], markup=False)
    if interrupted:
        raise KeyboardInterrupt
    if failure:
        raise CommandFailedError(failure)


# Less than this is "did not move" (the encoders' resolution is far finer).
MIN_JOG_MOVE_DEG = 0.01


def _jog_failure(name: str, moved: float | None, number: int | None, jog: dict[str, Any], motion_error: str) -> str:
    """Why a continuous jog of ``name`` failed, '' when it ran as asked: stopped by the deadman or
    restarted after it, stopped by the safe range or a stream error, held at a limit, or did not move."""
    ended = str(jog.get("ended") or "")
    if number is not None and jog.get("number") not in (None, number):
        return (f"jog {name}: the deadman stopped the jog and a late keep-alive started another "
                f"({jog.get('number', 0) - number} more); jog again")
    if ended and ended != "stopped by jog stop":
        return f"jog {name}: {ended}"
    if motion_error:
        return f"jog {name}: {motion_error}"
    if moved is not None and abs(moved) < MIN_JOG_MOVE_DEG:
        why = jog.get("limit") or "no reason reported: `cellctl status` and `cellctl logs` show the cell"
        return f"jog {name} did not move ({moved:+.2f} deg): {why}"
    return ""


def _joint_deg(client: ControlClient, name: str) -> float | None:
    return (client.call({"cmd": "status"})["status"].get("joints_deg") or {}).get(name)


@jog_app.command("cart", context_settings=_NEGATIVE_OK)
def jog_cart(
    axis: str = typer.Argument(..., metavar="x|y|z|rz", help="Axis to jog."),
    step: str = typer.Argument(..., metavar="STEP", help="mm for x/y/z, degrees for rz."),
    frame: str = typer.Option("world", "--frame", metavar="hand|world", help="Frame of the axis."),
    json_out: bool = JsonOption,
    socket: str = SocketOption,
) -> None:
    """Jog the tool along/about one axis of the hand or world frame."""
    if axis not in ("x", "y", "z", "rz"):
        raise InputError(f"jog cart: axis {axis!r} is not one of x, y, z, rz")
    if frame not in ("hand", "world"):
        raise InputError(f"jog cart: --frame {frame!r} is not one of hand, world")
    limit, unit = (MAX_JOG_STEP_DEG, "deg") if axis == "rz" else (MAX_JOG_STEP_MM, "mm")
    request = {"cmd": "jog_cart", "axis": axis, "step": _number(step, "STEP", limit, unit, "jog cart"), "frame": frame}
    _send(request, socket, json_out=json_out, timeout_s=60.0, no_wait=False, what=f"Jog {axis} ({frame})")


@jog_app.command("stop")
def jog_stop(
    json_out: bool = JsonOption,
    socket: str = SocketOption,
) -> None:
    """Stop a continuous jog under control (allowed to every cellctl-view member)."""
    _send({"cmd": "jog_stop"}, socket, json_out=json_out, timeout_s=10.0, no_wait=False, what="Jog stop")


def resolve(
    item: str = typer.Argument(..., metavar="ITEM", help="Ledger item id (cellctl items --json)."),
    outcome: str = typer.Option(..., "--outcome", metavar="placed|rejected", help="What became of the item."),
    note: str = typer.Option(..., "--note", metavar="TEXT", help=f"Why (1-{MAX_NOTE_CHARS} characters)."),
    json_out: bool = JsonOption,
    socket: str = SocketOption,
) -> None:
    """Resolve an item that needs attention: it was placed (boxed by hand) or rejected."""
    import re

    if not re.fullmatch(ITEM_PATTERN.strip("^$"), item):
        raise InputError(f"resolve: {item!r} is not an item id (like item-0123456789abcdef)")
    value = outcome.strip().lower()
    if value not in ("placed", "rejected"):
        raise InputError(f"resolve: --outcome {outcome!r} is not one of placed, rejected")
    if not 1 <= len(note.strip()) <= MAX_NOTE_CHARS or len(note) > MAX_NOTE_CHARS:
        raise InputError(f"resolve: --note must be 1-{MAX_NOTE_CHARS} characters, got {len(note)}")
    _send({"cmd": "resolve_item", "item": item, "outcome": value, "note": note}, socket, json_out=json_out,
          timeout_s=5.0, no_wait=False, what=f"Resolve {item} as {value}")


boxes_app = typer.Typer(help="The box rack: record a box exchange.", no_args_is_help=True)


@boxes_app.command("exchange")
def boxes_exchange(
    note: str = typer.Option(..., "--note", metavar="TEXT",
                             help=f"Who shipped the full boxes, where to (1-{MAX_NOTE_CHARS} characters)."),
    json_out: bool = JsonOption,
    socket: str = SocketOption,
) -> None:
    """Record that the full boxes were shipped and empty ones put in the rack: a new box set,
    every box free again.  Only while the cell is Stopped, Idle, Aborted or Complete, with no
    item in the pads or on its way to a box."""
    if not 1 <= len(note.strip()) <= MAX_NOTE_CHARS or len(note) > MAX_NOTE_CHARS:
        raise InputError(f"boxes exchange: --note must be 1-{MAX_NOTE_CHARS} characters, got {len(note)}")
    _send({"cmd": "exchange_boxes", "note": note}, socket, json_out=json_out, timeout_s=5.0, no_wait=False,
          what="Box exchange")


def estop(
    json_out: bool = JsonOption,
    timeout_s: float = TimeoutOption,
    socket: str = SocketOption,
) -> None:
    """Emergency stop through the controller (Abort). Allowed to every cellctl-view member.

    The hardware E-stop chain is the real safety function; this is a software stop.
    When the control socket cannot take it (busy, or no answer), it goes through
    the daemon's stop socket beside it, which takes stop requests only."""
    try:
        _send({"cmd": "estop"}, socket, json_out=json_out, timeout_s=timeout_s, no_wait=False, what="E-stop")
    except DaemonUnavailableError as err:
        reserved = stop_socket_path(socket_path(socket))
        if not reserved.exists():
            raise
        err_console.print(f"E-stop: {err}; sending it through the stop socket {reserved}")
        _send({"cmd": "estop"}, str(reserved), json_out=json_out, timeout_s=timeout_s, no_wait=False, what="E-stop")


def io(
    force: str = typer.Option(None, "--force", metavar="NAME=0|1", help="Force an output (Maintenance/Manual)."),
    json_out: bool = JsonOption,
    socket: str = SocketOption,
) -> None:
    """Show the inputs (E-stop chain, door, air pressure, vacuum, buttons) and the outputs, or force an output."""
    if force is not None:
        name, sep, value = force.partition("=")
        if not sep or value not in ("0", "1") or not name:
            raise InputError(f"--force: expected NAME=0 or NAME=1, got {force!r}")
        _send({"cmd": "force_output", "name": name, "on": value == "1"}, socket, json_out=json_out,
              timeout_s=5.0, no_wait=False, what=f"Force {name}={value}")
        return
    with ControlClient(socket_path(socket)) as client:
        state = client.call({"cmd": "io"})["io"]
    if json_out:
        emit_json(state)
        return
    inputs = state.get("inputs")
    if inputs:
        table = Table("input", "value", "meaning", title="inputs")
        meaning = {"estop_healthy": ("E-stop chain closed", "E-stop chain OPEN"),
                   "door_closed": ("door closed", "door OPEN"),
                   "air_pressure_ok": ("air pressure ok", "air pressure LOW"),
                   "start_button": ("pressed", "-"), "reset_button": ("pressed", "-")}
        for key, (on_text, off_text) in meaning.items():
            if key in inputs:
                table.add_row(key, "1" if inputs[key] else "0", on_text if inputs[key] else off_text)
        for pad, on in enumerate(inputs.get("vacuum") or [], start=1):
            table.add_row(f"vacuum_{pad}", "1" if on else "0", "holds" if on else "-")
        shown = set(meaning) | {f"vacuum_{i}" for i in range(1, 5)}
        for key, on in (inputs.get("signals") or {}).items():
            if key not in shown:
                table.add_row(key, "1" if on else "0", "")
        console.print(table)
    table = Table("output", "value", title="outputs" + (" (dry run)" if state.get("dry_run") else ""))
    for name, on in state["outputs"].items():
        table.add_row(name, "1" if on else "0")
    console.print(table)


def logs(
    lines: int = typer.Option(50, "-n", "--lines", min=1, max=1000, help="How many recent events."),
    json_out: bool = JsonOption,
    socket: str = SocketOption,
) -> None:
    """Recent log events of the daemon (journalctl -u cellctl has them all)."""
    with ControlClient(socket_path(socket)) as client:
        events = client.call({"cmd": "logs", "lines": lines})["logs"]
    for event in events:
        if json_out:
            emit_json(event)
        else:
            extra = " ".join(f"{k}={v}" for k, v in event.items() if k not in ("timestamp", "level", "event"))
            console.print(f"{event.get('timestamp', '')} {event.get('level', ''):7} {event.get('event', '')} {extra}",
                          markup=False)


def register(app: typer.Typer) -> None:
    app.command("status")(status)
    for name in PACKML_HELP:
        app.command(name)(_packml(name))
    app.command("mode")(mode)
    app.command("home")(home)
    app.add_typer(jog_app, name="jog")
    app.command("estop")(estop)
    app.command("io")(io)
    app.command("resolve")(resolve)
    app.add_typer(boxes_app, name="boxes")
    app.command("logs")(logs)
    _ = err_console  # human errors go through cellctl.cli.main
