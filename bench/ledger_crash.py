"""Ledger crash safety, exhaustive: SIGKILL the daemon at EVERY ledger write
N = 1..W of a daemon's life with one (or two) items, before and after COMMIT
-> the section "## Ledger crash safety" of docs/reliability.md.

    .venv/bin/python bench/ledger_crash.py [--items 1|2] [--speed 2] [--when before,after]
                                           [--first 1] [--last W] [--out DIR] [--no-doc]
                                           [--merge EARLIER.json] | --render RUN.json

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

from bench.provenance import source_commit  # noqa: E402
from cellctl.errors import CellError  # noqa: E402

from tests.cellctl.daemon.test_ledger_crash import (  # noqa: E402
    CrashCell,
    DaemonRun,
    RoundResult,
    _items,
    _trace,
    integrity_check,
)

HEADING = "## Ledger crash safety"
DOC = ROOT / "docs" / "reliability.md"


def traced_life(cell: CrashCell, items: int, timeout_s: float = 180.0, tries: int = 3) -> list[dict[str, Any]]:
    """The write points of a normal life without a kill: the items placed, then the
    operator's Stop (a life whose item the loaded machine rejected is traced again)."""
    for attempt in range(1, tries + 1):
        trace = cell.folder / f"traced-{attempt}.trace.jsonl"
        before = {r["item_id"] for r in _items(cell.ledger_path)} if cell.ledger_path.exists() else set()
        daemon = DaemonRun(cell, f"traced-{attempt}", trace=trace)
        try:
            if not daemon.wait_ready():
                raise SystemExit(f"the traced daemon did not start:\n{daemon.log_tail()}")
            try:
                cell.production(daemon)
                feed_items(cell, daemon, cell.ledger_path, items, timeout_s, wait_final=True)
                with daemon.client() as client:  # the operator's Stop: its transitions end the life
                    client.wait(client.call({"cmd": "stop"})["serial"], 30.0)
                time.sleep(1.0)  # the recorder thread commits them
            except CellError as err:  # an abort on the loaded machine: not a normal life
                print(f"traced life {attempt}: {err}", flush=True)
                continue
        finally:
            daemon.close()
            cell.clean_plant()
        new = [r for r in _items(cell.ledger_path) if r["item_id"] not in before]
        if len(new) == items and all(r["state"] == "placed" for r in new):
            return _trace(trace)
        print(f"traced life {attempt}: items ended {[r['state'] for r in new]}; tracing again", flush=True)
    raise SystemExit(f"no normal life in {tries} tries (items not placed on this machine)")


def feed_items(cell: CrashCell, daemon: DaemonRun, ledger: Path, items: int, timeout_s: float,
               wait_final: bool = False) -> int:
    """Feed ``items``, the next one once the previous is final in the ledger; returns how many were fed."""
    fed = 0
    before = {r["item_id"] for r in _items(ledger)} if ledger.exists() else set()
    deadline = time.monotonic() + timeout_s
    while fed < items and daemon.process.poll() is None:
        cell.feed()
        fed += 1
        if fed == items and not wait_final:
            break
        while daemon.process.poll() is None and time.monotonic() < deadline:
            records = [r for r in _items(ledger) if r["item_id"] not in before] if ledger.exists() else []
            if len(records) >= fed and records[fed - 1]["state"] in ("placed", "rejected", "needs_attention"):
                break
            time.sleep(0.2)
    return fed


def run_point(cell: CrashCell, spec: str, items: int, timeout_s: float, next_spec: str | None,
              ledger: Path | None = None, stop_at_end: bool = False, resume: bool = False,
              feed: bool = True) -> RoundResult:
    """One kill round; ``stop_at_end``: the operator stops the machine once the
    items are final (the write is one of the Stop's transitions); ``resume``: a
    kill before an arrival's COMMIT, the restarted daemon is started and must
    record that item (CrashCell.round)."""
    def feed_all(daemon: DaemonRun) -> None:
        feed_items(cell, daemon, ledger or cell.ledger_path, items, timeout_s, wait_final=stop_at_end)
        if stop_at_end and daemon.process.poll() is None:
            with daemon.client() as client:
                client.call({"cmd": "stop"})
            daemon.wait_exit(30.0)

    # No in-round retries: another item's life would shift the write numbers.
    return cell.round(spec, feed=feed_all if ledger is None and feed else False, ledger=ledger,
                      timeout_s=timeout_s, next_kill_at=None if resume else next_spec, resume=resume,
                      max_retries=0)


def judge(result: RoundResult, expected: dict[str, Any] | None) -> dict[str, Any]:
    """The round's verdict: what the operator finds after the restart.  ``expected``:
    the traced life's write N (a kill elsewhere means the life went another way)."""
    fed = result.fed
    problems = []
    if result.returncode != -9:
        problems.append(f"not killed (returncode {result.returncode}): {result.error.splitlines()[0] if result.error else ''}")
    if result.integrity != "ok":
        problems.append(f"integrity: {result.integrity}")
    killed = result.killed_at or {}
    arrival_uncommitted = killed.get("method") == "add_item" and result.point.endswith(":before")
    if result.resumed:
        problems.append(f"after the restart: {result.resumed}")
    if len(result.new_items) != fed:
        problems.append(f"{len(result.new_items)} ledger records for {fed} fed item(s)")
    deviated = ""
    if result.error and result.returncode is None:
        deviated = result.error.splitlines()[0]
    elif expected is not None and (killed.get("method"), killed.get("step")) != (expected["method"], expected["step"]):
        deviated = (f"killed at {killed.get('method')}/{killed.get('step')}, not the traced life's "
                    f"{expected['method']}/{expected['step']}")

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
        "arrival_uncommitted": arrival_uncommitted,
        "unrecorded_item": arrival_uncommitted and len(result.new_items) < fed,
        "problems": problems, "deviated": deviated,
    }


def describe(row: dict[str, Any]) -> str:
    if not row["items"]:
        return "no item record"
    parts = []
    for item in row["items"]:
        if item["state"] == "needs_attention":
            attention = item["attention"]
            parts.append(f"needs_attention: {attention['step']} — {attention['reason']}")
        else:
            parts.append(item["state"] + (f" ({item['box']})" if item["box"] else ""))
    text = "; ".join(parts)
    if row["arrival_uncommitted"]:
        text += " (after Start: recorded from the blocked arrival beam)"
    return text


def render(rows: list[dict[str, Any]], meta: dict[str, Any]) -> str:
    problems = [r for r in rows if r["problems"]]
    kinds = Counter((r["write"] or {}).get("method", "?") for r in rows)
    lines = [
        HEADING,
        "",
        f"Written by `{meta['command']}`{_at_commit(meta)} on {meta['host']} ({meta['machine']}, "
        f"Python {meta['python']}), "
        f"{meta['date']}; load average {meta['load']} on {meta['cpus']} cores shared with other work. "
        f"Plant speed K = {meta['speed']}; {meta['items']} item(s) per life (cloth No.1); "
        f"W = {meta['writes']} writes in the traced life; real time {meta['real_s']:.0f} s"
        + (f"; rows of {meta['merged']}" if meta.get("merged") else "") + ".",
        "",
        "The daemon (the whole cell, `cellctl daemon` on `cellctl sim serve`) is SIGKILLed at its "
        "N-th ledger write, for every N = 1..W of its life and both before COMMIT (the statements ran) and "
        "right after it (`CELLCTL_LEDGER_KILL_AT=N:before|after`: the daemon runs under "
        "`tests/cellctl/ledger/kill_hook.py`, an observer of the ledger's write transactions). "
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
    uncommitted = [r for r in rows if r["arrival_uncommitted"]]
    lines += ["", "### Findings", ""]
    if uncommitted:
        recorded = [r for r in uncommitted if not r["unrecorded_item"]]
        ends = ", ".join(sorted({i["state"] for r in recorded for i in r["items"][-1:]}))
        lines.append(
            f"* Killed before the COMMIT of `add_item` ({len(uncommitted)} kill(s)): the item had passed the "
            "model station's photo-eye but the ledger had not recorded it (nor acknowledged it). The restarted "
            "daemon, once the operator starts it, finds the beam already blocked and records the item then "
            "(cellctl/supervisor/cycle.py `wait_arrival`, an edge that came while nobody watched): "
            f"{len(recorded)} of {len(uncommitted)} recorded exactly once, ended {ends or '-'}.")
        background = [r for r in recorded if "nothing differs from the background" in json.dumps(r["items"])]
        if background:
            lines.append(
                f"* Of these, {len(background)} could not be modelled: \"model failed: item photo: no item found "
                "on the belt (nothing differs from the background)\". The restarted cell takes the model "
                "camera's background photo (the empty belt) at start-up (cellctl/cell/controller.py "
                "`CellController._start`), and the unrecorded item lay in view then; the reason the operator "
                "reads is wrong (the item is there), and every later item of that daemon is segmented "
                "against a background that shows it. Not the ledger's: reported to the lead (take the "
                "background when the model station is known empty, or again after such an arrival).")
    totals = meta["totals"]
    lines.append(
        f"* The ledger of the run that wrote this section, at its end: {totals['ledger_records']} records "
        f"({totals['unique']} distinct ids) for "
        f"{totals['fed']} items fed in all (traced lives, kills, lives that went another way), "
        f"{totals['mid_step']} left mid-step, integrity_check {totals['integrity']}.")
    if meta["deviated"]:
        lines.append(
            f"* {len(meta['deviated'])} kill round(s) were run again because the life went another way on the "
            "loaded machine before write N (the cycle rejected or flagged the item, or the machine aborted: "
            "that shifts the numbering): " + "; ".join(f"{d['point']}: {d['deviated']}" for d in meta["deviated"][:8])
            + ("; …" if len(meta["deviated"]) > 8 else "") + ". Their ledger checks are in ledger_crash.json.")
    if meta.get("reset_retries"):
        lines.append(
            f"* {len(meta['reset_retries'])} time(s) the first Reset after a restart aborted; Clear + Reset, or "
            f"else a restart of the daemon, went through (first reason: {meta['reset_retries'][0]!r}). Not the "
            "ledger: the servo link's pty still held the tail of an SLCAN frame that the killed daemon had "
            "begun to read; the restarted daemon takes it for a frame and its link keeps failing with that "
            "line. Reported to the lead (the SLCAN transport could drop input up to the first frame end when "
            "it opens).")
    if problems:
        lines.append(f"* {len(problems)} kill(s) with a problem: see the table's last column.")
    if not problems:
        lines.append("* No kill damaged the ledger: after every one, integrity_check was ok, every fed item had "
                     "exactly one record, none was left mid-step, and each one's state (final, or "
                     "needs_attention with the step, the reason and the check) says what happened.")
    lines.append("")
    return "\n".join(lines)


def write_doc(section: str) -> None:
    """Replace this section (from its heading to the next ``## `` heading) or append it;
    the other sections are written by hand or by another bench and kept."""
    text = DOC.read_text() if DOC.exists() else ""
    head, found, rest = text.partition(HEADING + "\n")
    if not found:
        DOC.write_text((text.rstrip() + "\n\n" if text.strip() else "") + section)
        return
    after = rest.find("\n## ")
    tail = rest[after + 1:] if after >= 0 else ""
    DOC.write_text(head + section.rstrip("\n") + "\n" + ("\n" + tail if tail else ""))


def quoted_command(argv: list[str]) -> str:
    """The command line anyone can run from the repository: the run's folder left out
    (it changes no figure), an earlier run's file named by its role."""
    words, skip = [".venv/bin/python", "bench/ledger_crash.py"], False
    for index, word in enumerate(argv):
        if skip:
            skip = False
            continue
        if word == "--out":
            skip = True
        elif word.startswith("--out="):
            continue
        elif word == "--merge":
            words += ["--merge", "EARLIER/ledger_crash.json"]
            skip = True
        else:
            words.append(word)
    return " ".join(words)


def _at_commit(meta: dict[str, Any]) -> str:
    return f" at commit {meta['commit']}" if meta.get("commit") else ""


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
    parser.add_argument("--merge", type=Path, default=None,
                        help="ledger_crash.json of an earlier run: its rows for N < --first come first")
    parser.add_argument("--render", type=Path, default=None,
                        help="only write the section again from a finished run's ledger_crash.json")
    args = parser.parse_args(argv)
    if args.render is not None:
        saved = json.loads(args.render.read_text())
        write_doc(render(saved["rows"], saved["meta"]))
        print(f"wrote {DOC.relative_to(ROOT)}", flush=True)
        return 0
    whens = [w for w in args.when.split(",") if w]
    folder = args.out or Path(tempfile.mkdtemp(prefix="cellctl-ledger-crash-"))
    folder.mkdir(parents=True, exist_ok=True)
    started = time.monotonic()
    cell = CrashCell(folder, speed=args.speed)
    rows: list[dict[str, Any]] = []

    attempts_deviated: list[dict[str, Any]] = []

    def record(result: RoundResult, expected: dict[str, Any] | None, fresh: bool = False) -> bool:
        """Keep the round's row; False when its life deviated (to be run again)."""
        row = judge(result, expected)
        row["fresh_file"] = fresh
        damaged = row["integrity"] != "ok" or any("still in step" in p for p in row["problems"])
        if row["deviated"] and not damaged:  # a damaged ledger is a finding whichever way the life went
            attempts_deviated.append(row)
            print(json.dumps({"point": row["point"], "deviated": row["deviated"]}), flush=True)
            return False
        rows.append(row)
        print(json.dumps({k: row[k] for k in ("point", "write", "integrity", "records", "real_s", "problems")}),
              flush=True)
        (folder / "ledger_crash.json").write_text(json.dumps(
            {"life": life, "rows": rows, "deviated": attempts_deviated}, indent=1))
        return True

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
                                     ledger=folder / f"fresh-{n}-{when}.sqlite3"), None, fresh=True)
        last = min(args.last or writes, writes)
        specs = [f"{n}:{when}" for n in range(args.first, last + 1) for when in whens]
        start_up = sum(1 for w in life if w["method"] in ("session_start", "recover"))
        # Items are fed from the first arrival on (a kill at an earlier write leaves none on the belt).
        first_arrival = min(i for i, w in enumerate(life, start=1) if w["method"] == "add_item")
        # After the items' last write: the transitions of the operator's Stop.
        last_item_write = max(i for i, w in enumerate(life, start=1) if w["item"] is not None)
        for index, spec in enumerate(specs):
            following = specs[index + 1] if index + 1 < len(specs) else None
            if following is not None and int(following.split(":")[0]) <= start_up:
                following = None  # the restart itself would die there
            n, _, when = spec.partition(":")
            resume = when == "before" and life[int(n) - 1]["method"] == "add_item"
            for attempt in range(3):
                result = run_point(cell, spec, args.items, args.timeout, following if attempt == 0 else None,
                                   stop_at_end=int(n) > last_item_write, resume=resume,
                                   feed=int(n) >= first_arrival)
                if record(result, life[int(n) - 1]):
                    break
        records = _items(cell.ledger_path)
        totals = {"ledger_records": len(records), "fed": len(cell.fed),
                  "unique": len({r["item_id"] for r in records}),
                  "mid_step": sum(1 for r in records if r["current_step"] is not None),
                  "integrity": integrity_check(cell.ledger_path)}
    finally:
        cell.close()
    meta = {
        "command": quoted_command(list(argv if argv is not None else sys.argv[1:])), "commit": source_commit(),
        "host": platform.node(), "machine": platform.machine(), "python": platform.python_version(),
        "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "load": " / ".join(f"{v:.1f}" for v in os.getloadavg()), "cpus": os.cpu_count(),
        "speed": args.speed, "items": args.items, "writes": writes, "real_s": time.monotonic() - started,
        "reset_retries": list(cell.reset_retries), "deviated": attempts_deviated, "totals": totals,
    }
    if args.merge is not None:
        earlier = json.loads(args.merge.read_text())
        kept = [r for r in earlier["rows"] if r.get("fresh_file") or int(r["point"].split(":")[0]) < args.first]
        rows[:0] = [r for r in kept if not (r.get("fresh_file") and args.first == 1)]
        meta["deviated"] = earlier.get("deviated", []) + meta["deviated"]
        meta["merged"] = f"N < {args.first} and the fresh files from an earlier run of the same harness"
    (folder / "ledger_crash.json").write_text(json.dumps({"life": life, "rows": rows, "meta": meta}, indent=1))
    section = render(rows, meta)
    (folder / "ledger_crash.md").write_text(section)
    if not args.no_doc:
        write_doc(section)
        print(f"wrote {DOC.relative_to(ROOT)}", flush=True)
    print(f"{len(rows)} kills, {sum(1 for r in rows if r['problems'])} with problems; results in {folder}")
    return 1 if any(r["problems"] for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())
