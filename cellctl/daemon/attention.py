"""What the operator must do now: the ``attention`` list of ``cellctl status``.

Every finding is ``{"what": ..., "do": ...}`` in an operator's words: every fault that needs an operator tells them, in
``cellctl status``, what happened and what to do.  The findings come from what the daemon can see:
the PackML state and the reason of the command that put it there, the
safety and vacuum inputs of the I/O coupler, the drives' fault codes, and
the ledger's items that need attention.  A fault the cell recovers from by
itself (a short air-pressure drop: Suspended, then Execute again) is listed
too, with "nothing to do" advice, so the operator knows why it waits.

>>> from types import SimpleNamespace as NS
>>> inputs = {"estop_healthy": False, "door_closed": True, "air_pressure_ok": True, "vacuum": [False] * 4}
>>> findings = findings_for(state="Aborted", stop_reason="E-stop chain opened", inputs=inputs)
>>> findings[0]["what"]
'The E-stop chain is open (an E-stop button is pressed or the safety relay is open).'
>>> "reset button" in findings[0]["do"]
True
"""

from __future__ import annotations

from typing import Any, Iterable

# Above this many flagged items the list names the first few and the count.
MAX_ITEMS_LISTED = 5

RESTART = "then `cellctl clear`, `cellctl reset` and `cellctl start`"
# A safety trip latches until the reset button's rising edge (cellctl.supervisor.interlocks).
ACKNOWLEDGE = ("press the reset button on the cell (it acknowledges the safety trip and clears the abort), "
               "then `cellctl reset` and `cellctl start`")
SAFETY_WORDS = ("E-stop", "door", "safety")
# What to do about a stop that is not confirmed, by part (cellctl.supervisor.interlocks.SafeStop).
UNCONFIRMED_STOP_ADVICE = {
    "drives": ("Keep out of the cell: the drives named may still move. The cell repeats the quick stop every "
               "0.1 s and has asked the next layer (the STO request on the I/O coupler where the cell has one, "
               "and the belt stop); check the drives' CAN bus (cable, adapter, drive power)."),
    "belt": ("The cell repeats the belt stop every 0.1 s; check the conveyor drive and its network cable (the "
             "drive's own communication watchdog stops the belt if the link stays silent)."),
    "sto request": "Check the I/O coupler's power and network cable; switch the cell off at the main switch if the drives move.",
    "abort": ("The cell stays in Aborting and repeats the stops every 0.2 s until the devices named confirm them; "
              "check those devices. Clear is possible once the cell is Aborted."),
}


def findings_for(*, state: str, stop_reason: str = "", stop_source: str = "", inputs: dict[str, Any] | None = None,
                 io_error: str = "", drive_faults: dict[str, str] | None = None,
                 flagged_items: Iterable[dict[str, Any]] = (), held_item: str | None = None,
                 cycle_error: str = "", homing_error: str = "", compressor_on: bool = True,
                 boxes: dict[str, Any] | None = None,
                 unconfirmed_stops: dict[str, str] | None = None) -> list[dict[str, str]]:
    """The findings for one snapshot of the cell (pure, for tests and docs)."""
    out: list[dict[str, str]] = []
    items = list(flagged_items)

    def add(what: str, do: str) -> None:
        out.append({"what": what, "do": do})

    # First: a stop that was asked for and not carried out is the most urgent finding.
    for part, why in sorted((unconfirmed_stops or {}).items()):
        add(f"Safe stop not confirmed ({part}): {why}.", UNCONFIRMED_STOP_ADVICE.get(part, UNCONFIRMED_STOP_ADVICE["abort"]))

    if io_error:
        add(f"The I/O coupler does not answer ({io_error}).",
            "Check the coupler's power and its network cable; the daemon reconnects by itself when it answers. "
            + ("If it stays down, " + RESTART + " once it is back." if state == "Aborted" else ""))
    if inputs is not None:
        if not inputs.get("estop_healthy", True):
            add("The E-stop chain is open (an E-stop button is pressed or the safety relay is open).",
                "Make sure the cell is safe, release the E-stop, " + ACKNOWLEDGE + ".")
        if not inputs.get("door_closed", True):
            add("The cell door is open.", "Close the door when nobody is inside, " + ACKNOWLEDGE + ".")
        # With the compressor off (Stopped, before Reset) low pressure is expected.
        if not inputs.get("air_pressure_ok", True) and compressor_on:
            add("The air pressure is low (pressure switch open).",
                "Check the compressor and the air supply. The cell waits in Suspended and resumes by itself "
                "once the pressure has been back for a few seconds.")
        vacuum = list(inputs.get("vacuum") or [])
        holding = [str(pad) for pad, on in enumerate(vacuum, start=1) if on]
        if holding and state != "Execute" and held_item is None:
            # A pick or place that failed with the item still on the cups flags it (cellctl/supervisor/cycle.py).
            in_pads = [item["item_id"] for item in items
                       if (item.get("attention") or {}).get("step") in ("pick", "place")]
            release = ("Switch to Maintenance (`cellctl mode maintenance`), hold the item, release it with "
                       "`cellctl io --force valve_N=0` for each pad, ")
            if len(in_pads) == 1:
                add(f"Suction pad(s) {', '.join(holding)} hold something: most likely item {in_pads[0]}, "
                    "flagged when its cycle stopped at the pick or the place.",
                    release + "put it into its box or aside and record which with "
                    f"`cellctl resolve {in_pads[0]} --outcome placed|rejected --note TEXT`; "
                    "Start is refused until the pads are free.")
            else:
                add(f"Suction pad(s) {', '.join(holding)} hold something that the ledger does not expect.",
                    release + "put it aside and resolve it with `cellctl resolve ITEM --outcome rejected "
                    "--note TEXT`; Start is refused until the pads are free.")
        elif held_item is not None and state != "Execute":
            if holding:
                add(f"Item {held_item} is held by the suction pads.",
                    "`cellctl reset` and `cellctl start` carry it on into its box.")
            else:
                add(f"Item {held_item} should be in the pads, but no vacuum switch reports it.",
                    "Look for it under the arm and between the belt and the boxes; the cycle flags it when it resumes.")
    for drive, fault in sorted((drive_faults or {}).items()):
        add(f"Drive {drive} reports a fault ({fault}).",
            "`cellctl reset` clears it; if it comes back, check that drive's motor cable and brake before a restart.")
    if homing_error:
        add(f"Homing failed: {homing_error}.", "Check the joint named, then `cellctl home --joint NAME` again.")
    if boxes is not None and boxes.get("total") and not boxes.get("free"):
        running = state in ("Execute", "Starting", "Unholding", "Unsuspending")
        add(f"Every box of box set {boxes.get('box_set')} is given out ({boxes['total']} of {boxes['total']}).",
            ("`cellctl stop` (the cell stops before the next pick anyway), then s" if running else "S")
            + "hip the full boxes, put empty ones in the rack and record it with "
            "`cellctl boxes exchange --note TEXT`; "
            + (RESTART if state in ("Aborted", "Aborting") else "then `cellctl reset` and `cellctl start`") + ".")
    if state == "Aborted" and not out:
        why = stop_reason or "no reason recorded"
        what = f"The cell stopped at once (Aborted): {why}."
        if stop_source == "cycle" or cycle_error:
            what = f"The pick cycle failed and the cell stopped at once (Aborted): {cycle_error or why}."
        if any(word in why for word in SAFETY_WORDS):
            add(what, "Once the cell is safe, " + ACKNOWLEDGE + ".")
        else:
            add(what, "Fix the cause named, " + RESTART + ".")
    elif state == "Held":
        add(f"The cell is held{' by ' + stop_source if stop_source else ''}.", "`cellctl unhold` to continue.")
    elif state == "Suspended" and not any("air pressure" in f["what"] for f in out):
        add(f"The cell is suspended: {stop_reason or 'waiting for its supply'}.",
            "It resumes by itself when the condition clears; `cellctl unsuspend` otherwise.")
    elif state == "Stopped" and stop_source not in ("", "controller", "shutdown"):
        add(f"The cell is stopped ({stop_reason or 'Stop from ' + stop_source}).",
            "`cellctl reset` and `cellctl start` to produce again.")
    for item in items[:MAX_ITEMS_LISTED]:
        attention = item.get("attention") or {}
        step = attention.get("step") or "?"
        reason = attention.get("reason") or "no reason recorded"
        add(f"Item {item['item_id']} needs attention: {reason} (step {step}).",
            _find_item_advice(step) + f" Then `cellctl resolve {item['item_id']} --outcome placed|rejected "
            "--note TEXT` records what you did.")
    if len(items) > MAX_ITEMS_LISTED:
        add(f"{len(items) - MAX_ITEMS_LISTED} more items need attention.", "`cellctl items --state needs_attention` lists them.")
    return out


def _find_item_advice(step: str) -> str:
    """Where to look for an item whose whereabouts the cell does not know."""
    return {
        "model": "It is at the model station (under the entry camera) or just past it on the belt.",
        "index": "It is on the belt between the model station and the pick station, or past the belt end in the reject bin.",
        "recognize": "It is on the belt at the pick station.",
        "pick": "It is on the belt at the pick station, in the suction pads, or fallen near the belt.",
        "place": "It is in the suction pads, in or beside its box, or fallen between the belt and the box rack.",
    }.get(step, "Look along the belt, in the pads and at the box rack.")


def operator_attention(cell: Any) -> list[dict[str, str]]:
    """The findings of a running :class:`~cellctl.cell.controller.CellController`."""
    state = cell.machine.state.title
    last = cell.last_stop
    inputs = None
    io_error = ""
    compressor_on = True
    if cell.devices is not None:
        try:
            io = cell.devices.read_io()
            inputs = io.get("inputs")
            compressor_on = bool((io.get("outputs") or {}).get("compressor", True))
        except Exception as err:  # a DriverError: the coupler is the finding
            io_error = str(err)
    try:
        drive_faults = cell.drive_faults()
    except Exception as err:
        drive_faults = {"link": f"cannot read the drives: {err}"}
    flagged: list[dict[str, Any]] = []
    held_item = None
    if cell.ledger is not None and cell.mode == "cell":
        flagged = [r.as_dict() for r in cell.ledger.items(states=("needs_attention",))]
        held = cell.ledger.items(states=("held",))
        held_item = held[0].item_id if held else None
    # The cycle's failure is the cause only when the cycle itself stopped the cell last (not a door trip after it).
    cycle_error = (cell.cycle_error() if cell.worker is not None and state == "Aborted"
                   and last is not None and last.source == "cycle" else "")
    homing_error = cell.motion_status().get("homing_error", "") or ""
    try:
        unconfirmed = cell.unconfirmed_stops()
    except Exception as err:  # never hide the status because of it
        unconfirmed = {"abort": f"cannot tell: {err}"}
    return findings_for(state=state, stop_reason=last.reason if last else "", stop_source=last.source if last else "",
                        inputs=inputs, io_error=io_error, drive_faults=drive_faults, flagged_items=flagged,
                        held_item=held_item, cycle_error=cycle_error, homing_error=homing_error,
                        compressor_on=compressor_on, boxes=cell.boxes_status(), unconfirmed_stops=unconfirmed)
