"""Ledger crash safety, exhaustive: SIGKILL the daemon at EVERY ledger write
N = 1..W of a daemon's life with one (or two) items, before and after COMMIT
-> the section "## Ledger crash safety" at the end of docs/reliability.md.

    .venv/bin/python bench/ledger_crash.py [--items 1|2] [--speed 2] [--when before,after]
                                           [--first 1] [--last W] [--out DIR] [--no-doc]

One ``cellctl sim serve`` and one ledger for the run.  A traced daemon life
without a kill gives the write points: the session row, ``recover()``, the
transitions of Reset and Start, then the item's writes (W in all; the schema
migrations of a fresh file come first, killed on fresh files of their own).
Then for each N and each of before/after: the daemon dies at its N-th write
(``CELLCTL_LEDGER_KILL_AT=N:before|after``), is restarted without the hook,
and its ledger is checked: ``PRAGMA integrity_check``, every item fed so far
recorded exactly once (or, killed before its arrival's COMMIT, not at all),
none left mid-step, each one final or ``needs_attention`` with the step, a
reason and the operator's check.  The harness is
:class:`tests.cellctl.daemon.test_ledger_crash.CrashCell` (the make-test
version kills at the first write of each kind); as there, a restart already
carries the next round's hook unless that is a start-up write (N <= 2).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from collections import Counter
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.cellctl.daemon.test_ledger_crash import CrashCell, DaemonRun, RoundResult, _items, _trace  # noqa: E402

HEADING = "## Ledger crash safety"
DOC = ROOT / "docs" / "reliability.md"


def traced_life(cell: CrashCell, items: int, timeout_s: float = 180.0) -> list[dict[str, Any]]:
    """The write points of a life without a kill (the daemon stopped once the items are final)."""
    trace = cell.folder / "traced.trace.jsonl"
    daemon = DaemonRun(cell, "traced", trace=trace)
    try:
        if not daemon.wait_ready():
            raise SystemExit(f"the traced daemon did not start:\n{daemon.log_tail()}")
        cell.production(daemon)
        feed_items(cell, daemon, cell.ledger_path, items, timeout_s, wait_final=True)
        with daemon.client() as client:  # the operator's Stop: its transitions end the life
            client.wait(client.call({"cmd": "stop"})["serial"], 30.0)
        time.sleep(1.0)  # the recorder thread commits them
    finally:
        daemon.close()
        cell.clean_plant()
    return _trace(trace)


def feed_items(cell: CrashCell, daemon: DaemonRun, ledger: Path, items: int, timeout_s: float,
               wait_final: bool = False) -> int:
    """Feed ``items``, the next one once the previous is final in the ledger; returns how many were fed."""
    fed = 0
    deadline = time.monotonic() + timeout_s
    while fed < items and daemon.process.poll() is None:
        cell.feed()
        fed += 1
        if fed == items and not wait_final:
            break
        while daemon.process.poll() is None and time.monotonic() < deadline:
            records = _items(ledger) if ledger.exists() else []
            if len(records) >= fed and records[fed - 1]["state"] in ("placed", "rejected", "needs_attention"):
                break
            time.sleep(0.2)
    return fed


def run_point(cell: CrashCell, spec: str, items: int, timeout_s: float, next_spec: str | None,
              ledger: Path | None = None, stop_at_end: bool = False) -> RoundResult:
    """One kill round; ``stop_at_end``: the operator stops the machine once the
    items are final (the write is one of the Stop's transitions)."""
    def feed_all(daemon: DaemonRun) -> None:
        feed_items(cell, daemon, ledger or cell.ledger_path, items, timeout_s, wait_final=stop_at_end)
        if stop_at_end and daemon.process.poll() is None:
            with daemon.client() as client:
                client.call({"cmd": "stop"})
            daemon.wait_exit(30.0)

    return cell.round(spec, feed=feed_all if ledger is None else False, ledger=ledger, timeout_s=timeout_s,
                      next_kill_at=next_spec)


def judge(result: RoundResult, fed_total: int, unrecorded_total: int) -> dict[str, Any]:
    """The round's verdict: what the operator finds after the restart."""
    fed = result.fed
    problems = []
    if result.returncode != -9:
        problems.append(f"not killed (returncode {result.returncode}): {result.error.splitlines()[0] if result.error else ''}")
    if result.integrity != "ok":
        problems.append(f"integrity: {result.integrity}")
    killed = result.killed_at or {}
    arrival_uncommitted = killed.get("method") == "add_item" and result.point.endswith(":before")
    expected_items = fed - (1 if arrival_uncommitted else 0)
    if len(result.new_items) != expected_items:
        problems.append(f"{len(result.new_items)} ledger records for {fed} fed item(s)"
                        + (" (arrival not committed)" if arrival_uncommitted else ""))
    if result.items_after != fed_total - unrecorded_total - (1 if arrival_uncommitted else 0):
        problems.append(f"{result.items_after} records in the ledger for {fed_total} items fed so far")

    for item in result.new_items:
        if item["current_step"] is not None:
            problems.append(f"{item['item_id']} still in step {item['current_step']}")
        if item["state"] == "needs_attention":
            attention = item["attention"] or {}
            if not (attention.get("step") and attention.get("reason") and attention.get("check")):
                problems.append(f"{item['item_id']}: needs_attention without step/reason/check")
        elif item["state"] not in ("placed", "rejected"):
            problems.append(f"{item['item_id']} left {item['state']}")
    return {
        "point": result.point, "write": killed, "returncode": result.returncode, "integrity": result.integrity,
        "fed": fed, "records": len(result.new_items),
        "items": [{"state": i["state"], "attention": i["attention"], "box": i["box"]} for i in result.new_items],
        "plant_left": result.plant_left, "restart_state": result.restart_state, "real_s": result.real_s,
        "phases_s": result.phases_s, "retries": result.retries,
        "unrecorded_item": arrival_uncommitted,
        "unrecorded_item_left_in_cell": arrival_uncommitted and bool(result.plant_left),
        "problems": problems,
    }


def describe(row: dict[str, Any]) -> str:
    if not row["items"]:
        return "no item record" + (" (item left at the model station, unknown to the ledger)"
                                   if row["unrecorded_item_left_in_cell"] else "")
    parts = []
    for item in row["items"]:
        if item["state"] == "needs_attention":
            attention = item["attention"]
            parts.append(f"needs_attention: {attention['step']} — {attention['reason']}")
        else:
            parts.append(item["state"] + (f" ({item['box']})" if item["box"] else ""))
    return "; ".join(parts)


def render(rows: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    problems = [r for r in rows if r["problems"]]
    kinds = Counter((r["write"] or {}).get("method", "?") for r in rows)
    lines = [
        HEADING,
        "",
        f"Written by `{meta['command']}` on {meta['host']} ({meta['machine']}, Python {meta['python']}), "
        f"{meta['date']}; load average {meta['load']} on {meta['cpus']} cores shared with other work. "
        f"Plant speed K = {meta['speed']}; {meta['items']} item(s) per life (cloth No.1); "
        f"W = {meta['writes']} writes in the traced life; real time {meta['real_s']:.0f} s.",
        "",
        "Issue 7: the daemon (the whole cell, `cellctl daemon` on `cellctl sim serve`) is SIGKILLed at its "
        "N-th ledger write, for every N = 1..W of its life and both before COMMIT (the statements ran) and "
        "right after it (the hook in `Ledger._write()`, `CELLCTL_TEST_HOOKS=1 CELLCTL_LEDGER_KILL_AT=N:before|after`). "
        "A daemon's life on an existing ledger: the session row, `recover()`, the transitions of Reset and "
        "Start, then the item's writes; the schema migrations of a new file are killed on new files of their "
        "own. After each kill the daemon is restarted (its start-up runs `recover()`; the restart already "
        "carries the next round's hook, which fires only after Start, except before a start-up write) and "
        "the one ledger of the run is read: `PRAGMA integrity_check`, every item fed so far recorded exactly "
        "once, none left mid-step, each one final or `needs_attention` with the step, the reason and what the "
        "operator should check. Whatever the kill left on the belt or in the pads is then taken away "
        "(`DELETE /items/<id>`, the operator), and the next round resets the machine.",
        "",
        f"**Result: {len(rows)} kills, {len(rows) - len(problems)} without a problem; "
        f"integrity_check ok after {sum(1 for r in rows if r['integrity'] == 'ok')} of {len(rows)}.** "
        f"Writes killed by kind: {', '.join(f'{k} {v}' for k, v in sorted(kinds.items()))}.",
        "",
        "The make-test version (`tests/cellctl/daemon/test_ledger_crash.py`) kills once at the first write of "
        "each kind (session start, recover, a transition, add_item, and begin/end of every step with the "
        "records between) before COMMIT, and after COMMIT where the outcome differs; "
        "`tests/cellctl/ledger/test_kill_hook.py` kills a bare ledger process at every write of a life.",
        "",
        "| N | when | write killed | integrity | fed | records | what the operator sees after the restart | "
        "left in the cell (taken away) | problems | notes |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        n, _, when = row["point"].partition(":")
        n = f"{n} (fresh file)" if row.get("fresh_file") else n
        write = row["write"] or {}
        name = write.get("method", "-") + (f"/{write['step']}" if write.get("step") else "")
        left = ", ".join(f"{i['state']}" for i in row["plant_left"]) or "-"
        lines.append(f"| {n} | {when} | {name} | {row['integrity']} | {row['fed']} | {row['records']} | "
                     f"{describe(row)} | {left} | {'; '.join(row['problems']) or '-'} | "
                     f"{'; '.join('item fed again: ' + r for r in row['retries']) or '-'} |")
    gaps = [r for r in rows if r["unrecorded_item_left_in_cell"]]
    lines += ["", "### Findings", ""]
    if gaps:
        lines.append(
            f"* Killed before the COMMIT of `add_item` ({len(gaps)} kill(s)): the item has passed the model "
            "station's photo-eye but the ledger never heard of it. Nothing in the file is wrong (the arrival "
            "was not acknowledged), but after the restart the cycle waits for the next RISING edge of that "
            "photo-eye (drivers/conveyor/base.py `wait_photo_eye`), which the item already blocking the beam "
            "never gives: it would ride on unrecorded with the next item's arrival. Here the operator took it "
            "away (`DELETE /items/<id>`). Reported to the lead: the cycle (not the ledger) should treat a "
            "beam that is already blocked at the first arrival wait after a start-up as an arrival.")
    if meta.get("reset_retries"):
        lines.append(
            f"* {len(meta['reset_retries'])} time(s) the first Reset after a restart aborted and a Clear + Reset "
            f"went through (first reason: {meta['reset_retries'][0]!r}). Not the ledger: the servo link's pty still "
            "held the tail of an SLCAN frame that the killed daemon had begun to read, and the restarted "
            "daemon's first read takes it for a frame. Reported to the lead (the SLCAN transport could drop "
            "input up to the first frame end when it opens).")
    if problems:
        lines.append(f"* {len(problems)} kill(s) with a problem: see the table's last column.")
    if not gaps and not problems and not meta.get("reset_retries"):
        lines.append("* None: every kill left an intact ledger and an item state that says what happened.")
    lines.append("")
    return "\n".join(lines)


def write_doc(section: str) -> None:
    """Replace the section (the file's last one) or append it; the sections above are another bench's."""
    text = DOC.read_text() if DOC.exists() else ""
    head = text.partition(HEADING)[0].rstrip()
    DOC.write_text((head + "\n\n" if head else "") + section)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--items", type=int, choices=(1, 2), default=1)
    parser.add_argument("--speed", type=float, default=2.0)
    parser.add_argument("--when", default="before,after")
    parser.add_argument("--first", type=int, default=1)
    parser.add_argument("--last", type=int, default=None, help="last N (default: W of the traced life)")
    parser.add_argument("--timeout", type=float, default=180.0, help="real seconds per round")
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--no-doc", action="store_true")
    args = parser.parse_args(argv)
    whens = [w for w in args.when.split(",") if w]
    folder = args.out or Path(tempfile.mkdtemp(prefix="cellctl-ledger-crash-"))
    folder.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    cell = CrashCell(folder, speed=args.speed)
    rows: list[dict[str, Any]] = []
    unrecorded = 0

    def record(result: RoundResult, fresh: bool = False) -> None:
        nonlocal unrecorded
        row = judge(result, 0 if fresh else len(cell.fed), 0 if fresh else unrecorded)
        row["fresh_file"] = fresh
        unrecorded += 1 if row["unrecorded_item"] else 0
        rows.append(row)
        print(json.dumps({k: row[k] for k in ("point", "write", "integrity", "records", "real_s", "problems")}),
              flush=True)
        (folder / "ledger_crash.json").write_text(json.dumps({"life": life, "rows": rows}, indent=1))

    life: list[dict[str, Any]] = []
    try:
        full = traced_life(cell, args.items)
        migrations = [w for w in full if w["method"] == "migrate"]
        life = [w for w in full if w["method"] != "migrate"]
        writes = len(life)
        print(f"traced life: {writes} writes after {len(migrations)} migrations: " + ", ".join(
            f"{i} {w['method']}{'/' + w['step'] if w['step'] else ''}" for i, w in enumerate(life, start=1)), flush=True)
        if args.first == 1:  # the migrations of a fresh file, each on a file of its own
            for n in range(1, len(migrations) + 1):
                for when in whens:
                    record(run_point(cell, f"{n}:{when}", args.items, args.timeout, None,
                                     ledger=folder / f"fresh-{n}-{when}.sqlite3"), fresh=True)
        last = min(args.last or writes, writes)
        specs = [f"{n}:{when}" for n in range(args.first, last + 1) for when in whens]
        start_up = sum(1 for w in life if w["method"] in ("session_start", "recover"))
        # After the items' last write: the transitions of the operator's Stop.
        last_item_write = max(i for i, w in enumerate(life, start=1) if w["item"] is not None)
        for index, spec in enumerate(specs):
            following = specs[index + 1] if index + 1 < len(specs) else None
            if following is not None and int(following.split(":")[0]) <= start_up:
                following = None  # the restart itself would die there
            record(run_point(cell, spec, args.items, args.timeout, following,
                             stop_at_end=int(spec.split(":")[0]) > last_item_write))
    finally:
        cell.close()
    meta = {
        "command": "bench/ledger_crash.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "host": platform.node(), "machine": platform.machine(), "python": platform.python_version(),
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "load": " / ".join(f"{v:.1f}" for v in os.getloadavg()), "cpus": os.cpu_count(),
        "speed": args.speed, "items": args.items, "writes": writes, "real_s": time.monotonic() - started,
        "reset_retries": list(cell.reset_retries),
    }
    section = render(rows, meta)
    (folder / "ledger_crash.md").write_text(section)
    if not args.no_doc:
        write_doc(section)
        print(f"wrote {DOC.relative_to(ROOT)}", flush=True)
    print(f"{len(rows)} kills, {sum(1 for r in rows if r['problems'])} with problems; results in {folder}")
    return 1 if any(r["problems"] for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
