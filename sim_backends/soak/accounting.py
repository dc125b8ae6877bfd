"""The soak's figures from what it recorded: every item's ledger record
against the plant's truth, every fault's outcome (pure, no I/O).

An item is **accounted for** when the ledger and the plant agree on it:

* ``placed``: ledger placed, the plant has it in the box the ledger names,
  and it is the item ordered (not a wrong item);
* ``rejected``: ledger rejected WITH a reason, the plant has it in the reject bin;
* ``flagged``: ledger needs_attention with the step and the reason, so the
  operator is told where to look (the plant may have it anywhere; where it
  was is reported in ``flagged_where``).

``lost``: an item the cell cannot account for: no ledger record, a ledger
record not final (nor flagged) at the end, or a final record the plant
contradicts (placed but not in that box, rejected but not in the bin).
``duplicated``: ledger records that no fed item explains (a double arrival),
plus two items in one box within one box set.

>>> item = dict(number=1, shift=0, expected="box", ledger_id="a", ledger_state="placed", ledger_box="box-01",
...             reject_reason=None, attention_step=None, attention_reason=None, plant_state="in_box",
...             plant_box=0, box_index=0)
>>> classify(item)
('placed', '')
>>> classify({**item, "plant_box": 3})
('lost', 'ledger says placed in box-01 (plant box 1), the plant has it in_box 4')
"""

from __future__ import annotations

from collections import Counter, defaultdict
from typing import Any, Iterable

from sim_backends.soak.profiles import FAULT_KINDS, OPERATOR_KINDS

FINAL = ("placed", "rejected", "needs_attention")


def classify(item: dict[str, Any]) -> tuple[str, str]:
    """(``placed`` | ``rejected`` | ``flagged`` | ``wrong_item_placed`` | ``lost``, why)."""
    state, plant = item.get("ledger_state"), item.get("plant_state")
    where = f"{plant}" + (f" {item['plant_box'] + 1}" if item.get("plant_box") is not None else "")
    if item.get("ledger_id") is None:
        return "lost", f"no ledger record; the plant has it {where}"
    if state == "needs_attention":
        if item.get("attention_step") and item.get("attention_reason"):
            return "flagged", ""
        return "lost", "needs_attention without the step or the reason"
    if state == "placed":
        box_index = item.get("box_index")
        if plant == "in_box" and box_index is not None and item.get("plant_box") == box_index:
            if item.get("expected") == "reject":
                return "wrong_item_placed", f"a wrong item was placed in {item.get('ledger_box')}"
            return "placed", ""
        target = f" (plant box {box_index + 1})" if box_index is not None else ""
        return "lost", f"ledger says placed in {item.get('ledger_box')}{target}, the plant has it {where}"
    if state == "rejected":
        if not item.get("reject_reason"):
            return "lost", "rejected without a reason"
        if plant == "in_reject":
            return "rejected", ""
        return "lost", f"ledger says rejected, the plant has it {where}"
    return "lost", f"ledger state {state} is not final at the end; the plant has it {where}"


def duplicates(items: Iterable[dict[str, Any]], extra_records: int) -> int:
    """Two items in one box of one box set, plus ledger records no fed item explains.

    >>> a = dict(shift=0, plant_state="in_box", plant_box=2)
    >>> duplicates([a, dict(a), dict(a, shift=1)], extra_records=1)
    2
    """
    boxes = Counter((i["shift"], i["plant_box"]) for i in items if i.get("plant_state") == "in_box")
    return sum(n - 1 for n in boxes.values()) + int(extra_records)


def summarize(items: list[dict[str, Any]], faults: list[dict[str, Any]], *, extra_records: int,
              safety: dict[str, Any], run: dict[str, Any]) -> dict[str, Any]:
    """The JSON summary (the last stdout line of ``cellctl sim soak --json``)."""
    classes = Counter()
    reasons = []
    flagged_where = Counter()
    for item in items:
        cls, why = classify(item)
        classes[cls] += 1
        if cls == "flagged":
            flagged_where[str(item.get("plant_state"))] += 1
        if why:
            reasons.append(f"item {item['number']} ({item.get('plant_id')}): {why}")
    injected = Counter(f["kind"] for f in faults if f.get("fired_plant_s") is not None)
    outcomes = Counter(f.get("outcome") for f in faults if f.get("fired_plant_s") is not None)
    violations = int(safety.get("motion_while_estop_open", 0)) + int(safety.get("position_outside_safe_volume", 0))
    duplicated = duplicates(items, extra_records)
    accounted = classes["placed"] + classes["rejected"] + classes["flagged"]
    planned = int(run.get("items_planned", len(items)))
    summary = {
        "items": len(items),
        "items_planned": planned,
        "placed_correctly": classes["placed"],
        "rejected": classes["rejected"],
        "flagged_for_attention": classes["flagged"],
        "flagged_where": dict(flagged_where),
        "wrong_item_placed": classes["wrong_item_placed"],
        "lost": classes["lost"],
        "duplicated": duplicated,
        "accounted_for": accounted,
        "faults_injected": {kind: injected.get(kind, 0) for kind in FAULT_KINDS},
        "faults_total": sum(injected.values()),
        "recovered_automatically": outcomes["absorbed"] + outcomes["recovered"],
        "absorbed_without_leaving_execute": outcomes["absorbed"],
        "needed_operator_reset": int(run.get("operator_interventions", outcomes["operator"])),
        "operator_planned": outcomes["planned"],
        "daemon_kills": injected.get("daemon_kill", 0),
        "daemon_restarts": int(run.get("daemon_restarts", 0)),
        "safety_violations": violations,
        "safety": {k: safety.get(k, 0) for k in ("motion_while_estop_open", "position_outside_safe_volume")},
    }
    summary.update({k: v for k, v in run.items() if k not in summary and k not in ("operator_interventions",)})
    failures = list(reasons[:20])
    if summary["lost"]:
        failures.insert(0, f"{summary['lost']} item(s) lost")
    if duplicated:
        failures.insert(0, f"{duplicated} duplicated")
    if violations:
        failures.insert(0, f"{violations} safety violation(s)")
    if accounted != planned:
        failures.insert(0, f"{accounted} of {planned} items accounted for")
    if run.get("error"):
        failures.insert(0, str(run["error"]))
    summary["ok"] = not (summary["lost"] or duplicated or violations or accounted != planned or run.get("error"))
    summary["failures"] = failures
    return summary


# -- the fault matrix ---------------------------------------------------------

#: What the design says should happen (docs/reliability.md, "Fault matrix").
EXPECTED: dict[str, str] = {
    "modbus_drop": "short: the transport's retry absorbs it; longer than timeout × (retries + 1): the step fails, "
                   "item flagged if it was in a physical step, Abort, operator reset",
    "modbus_delay": "late answers within the timeout are absorbed; a late one past it is a timeout (as modbus_drop)",
    "modbus_exception": "the driver raises DeviceFaultError: step fails, Abort, operator reset",
    "modbus_disconnect": "reconnect within the retry absorbs it; longer: step fails, Abort, operator reset",
    "modbus_garbage": "a corrupt frame is a ProtocolError; the retry absorbs a short burst, else Abort",
    "can_frame_loss": "lost SYNC/RPDO frames are covered by the next period; a lost SDO reply is retried; "
                      "many lost: following error or heartbeat timeout, Abort",
    "can_bus_off": "no frames: heartbeat timeout of the drives, Abort, operator reset after the bus recovers",
    "drive_fault": "the drive latches the fault (EMCY): motion fails, item flagged if in pick/place, Abort, "
                   "reset clears the fault",
    "heartbeat_lost": "heartbeat consumer timeout: the drive counts as lost, Abort; after it returns, reset",
    "camera_black": "recognition or the model photo fails and is retried; past the retries the item is rejected "
                    "(not found) or flagged",
    "camera_frozen": "a repeated frame (same sequence number) is refused and re-grabbed; past the retries as black",
    "vacuum_leak": "while carrying: vacuum lost → the item drops, flagged needs_attention (place), Abort or reject",
    "air_pressure_drop": "Execute → Suspended; Unsuspend by itself after the pressure is stable for 2 s",
    "estop": "Abort at once (STO, quick stop; valves keep a held item); operator: release, reset button, "
             "take a held item off the pads, Reset, Start",
    "door_open": "as the E-stop: Abort; operator: close, reset button, Reset, Start",
    "hold": "Execute → Held at the next safe point; Unhold resumes the item",
    "stop": "Stop: the cycle stops at the next safe point (a physical step in progress is flagged); "
            "Reset + Start resume",
    "daemon_kill": "SIGKILL: the restarted daemon's ledger recover() flags every item caught mid-cycle; "
                   "the machine starts Stopped: operator Reset, Start",
}


def fault_matrix(faults: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (kind, cycle step at injection): how often, what the
    machine did, where the item ended, how often an operator was needed."""
    rows: dict[tuple[str, str], dict[str, Any]] = defaultdict(lambda: {
        "count": 0, "outcomes": Counter(), "items": Counter(), "operator": 0, "paths": Counter()})
    for fault in faults:
        if fault.get("fired_plant_s") is None:
            continue
        row = rows[(fault["kind"], fault.get("step") or "-")]
        row["count"] += 1
        row["outcomes"][fault.get("outcome") or "?"] += 1
        row["items"][fault.get("item_outcome") or "-"] += 1
        row["operator"] += 1 if fault.get("outcome") == "operator" else 0
        row["paths"][" → ".join(fault.get("state_path") or [])] += 1
    order = {kind: i for i, kind in enumerate(FAULT_KINDS)}
    out = []
    for (kind, step), row in sorted(rows.items(), key=lambda kv: (order.get(kv[0][0], 99), kv[0][1])):
        out.append({
            "kind": kind, "step": step, "count": row["count"], "expected": EXPECTED.get(kind, ""),
            "outcomes": dict(row["outcomes"]), "items": dict(row["items"]), "operator": row["operator"],
            "planned": kind in OPERATOR_KINDS[:2],
            "paths": dict(row["paths"].most_common(3)),
        })
    return out
