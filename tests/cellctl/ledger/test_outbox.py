"""The outbox: events written in the transaction of their record, kept until acknowledged."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest

from cellctl.ledger import ItemState, ItemTransitionError, Ledger, LedgerError
from cellctl.ledger.outbox import Outbox, OutboxFill, fill_message
from cellctl.supervisor.packml import Command, State, UnitMode

from .conftest import run_to

REPO = Path(__file__).resolve().parents[3]


@pytest.fixture
def outbox(ledger) -> Outbox:
    box = Outbox(ledger)
    box.enable(limit=1000)
    return box


def _events(outbox: Outbox) -> list[tuple[str, str | None]]:
    return [(e.event, e.item_id) for e in outbox.pending(limit=10_000)]


def test_a_placed_item_gives_recorded_then_placed_with_its_box_and_set(ledger, outbox, model_files):
    run_to(ledger, "shirt-1", model_files, "done")
    events = outbox.pending()
    assert [(e.event, e.item_id) for e in events] == [("recorded", "shirt-1"), ("placed", "shirt-1")]
    placed = events[1].message()
    assert placed["box"] == "B-1" and placed["box_set"] == 1 and placed["schema"] == 1
    assert placed["time"] == ledger.item("shirt-1").finished_at
    assert {"id", "seq", "event", "item", "time"} <= placed.keys()


def test_rejected_flagged_and_resolved_carry_their_reason(ledger, outbox, model_files):
    ledger.add_item("a")
    ledger.reject("a", "no model: photo too dark")
    run_to(ledger, "b", model_files, "pick")
    ledger.mark_attention("b", "vacuum lost")
    ledger.resolve("b", "placed", "found it in box B-1")
    messages = [e.message() for e in outbox.pending()]
    assert [(m["event"], m["item"]) for m in messages] == [
        ("recorded", "a"), ("rejected", "a"), ("recorded", "b"), ("flagged", "b"), ("resolved", "b")]
    assert messages[1]["reason"] == "no model: photo too dark"
    assert messages[3]["reason"] == "vacuum lost" and messages[3]["step"] == "pick"
    assert messages[4]["outcome"] == "placed" and messages[4]["note"] == "operator: found it in box B-1"


def test_ids_are_unique_and_seq_keeps_the_order_even_after_deletes(ledger, outbox):
    for n in range(5):
        ledger.add_item(f"i{n}")
    first = outbox.pending()
    assert outbox.acknowledge(e.seq for e in first) == 5 and outbox.pending() == []
    ledger.add_item("later")
    (later,) = outbox.pending()
    assert later.seq > max(e.seq for e in first)  # never reused
    ids = [e.event_id for e in first] + [later.event_id]
    assert len(set(ids)) == 6 and all(len(i) == 32 for i in ids)


def test_an_event_exists_only_with_its_record(ledger, outbox):
    ledger.add_item("x")
    with pytest.raises(ItemTransitionError):
        ledger.resolve("x", "placed", "not flagged")  # refused: rolled back
    ledger.reject("x", "torn")
    ledger.reject("x", "torn")  # idempotent: no second event
    assert _events(outbox) == [("recorded", "x"), ("rejected", "x")]


def test_a_box_exchange_sends_the_packing_list_of_the_closed_set(ledger, outbox, model_files):
    for item in ("p", "q"):
        run_to(ledger, item, model_files, "done")
    run_to(ledger, "r", model_files, "place")
    ledger.mark_attention("r", "dropped near the box")
    assert ledger.exchange_boxes("shipped to order 42") == 2
    exchange = outbox.pending()[-1].message()
    assert exchange["event"] == "box_set_exchanged" and exchange["item"] is None
    assert exchange["box_set"] == 1 and exchange["next_box_set"] == 2 and exchange["note"] == "shipped to order 42"
    assert exchange["items"] == [{"item": "p", "box": "B-1"}, {"item": "q", "box": "B-1"}]
    assert exchange["unconfirmed"] == [{"item": "r", "box": "B-1"}]


def _transition(sequence: int, to: State):
    return SimpleNamespace(command=Command.START, sequence=sequence, from_state=State.IDLE, to_state=to,
                           mode=UnitMode.PRODUCTION, source="api", reason="")


def test_state_changes_are_events(ledger, outbox):
    ledger.record_transition(_transition(1, State.STARTING))
    (event,) = [e.message() for e in outbox.pending()]
    assert event["event"] == "state" and event["to"] == "Starting" and event["state_current"] == 3
    assert event["command"] == "Start" and event["unit_mode"] == "Production"


def test_nothing_is_written_while_disabled(ledger):
    box = Outbox(ledger)
    ledger.add_item("before")
    assert box.fill() == OutboxFill(0, None, None)
    box.enable(limit=10)
    ledger.add_item("during")
    box.disable()
    ledger.add_item("after")
    assert _events(box) == [("recorded", "during")]


def test_a_full_outbox_refuses_the_record_and_says_so(ledger):
    box = Outbox(ledger)
    box.enable(limit=2)
    ledger.add_item("one")
    ledger.reject("one", "torn")
    with pytest.raises(LedgerError, match="outbox full"):
        ledger.add_item("two")
    assert [r.item_id for r in ledger.items()] == ["one"]  # the refused record is not there either
    ledger.record_transition(_transition(1, State.STARTING))  # state changes are skipped, not refused
    fill = box.fill()
    assert fill.full and fill.waiting == 2
    assert fill_message(fill).startswith("outbox full: 2 events not acknowledged by the broker since ")
    box.acknowledge([box.pending()[0].seq])
    ledger.add_item("two")
    assert _events(box) == [("rejected", "one"), ("recorded", "two")]


def test_the_limit_must_be_positive(ledger):
    with pytest.raises(LedgerError, match="positive integer, got 0"):
        Outbox(ledger).enable(limit=0)


# A controller that records an item up to its place and is killed at the place's
# commit (the kill hook of tests/cellctl/ledger/kill_hook.py): before it, after it.
CHILD = r"""
import sys
from pathlib import Path
from cellctl.ledger import Ledger
from cellctl.ledger.outbox import Outbox
photo, model = Path(sys.argv[2]), Path(sys.argv[3])
book = Ledger.open(sys.argv[1])
Outbox(book).enable(limit=100)
book.add_item("shirt-9")
for step in ("model", "index", "recognize", "pick", "place"):
    book.begin_step("shirt-9", step, box="B-4" if step == "place" else None)
    if step == "model":
        book.record_model("shirt-9", photo_path=photo, model_path=model)
    if step == "recognize":
        book.record_recognition("shirt-9", x_mm=0, y_mm=0, z_mm=680, theta_deg=0, fitness=0.9, found=True)
    book.end_step("shirt-9", step, ok=True)
print("not killed", flush=True)
"""


@pytest.mark.parametrize("when", ["before", "after"])
def test_sigkill_at_the_placing_commit_keeps_record_and_event_together(tmp_path, model_files, when):
    path = tmp_path / "ledger.sqlite3"
    env = {**os.environ, "CELLCTL_LEDGER_KILL_AT": f"end_step/place:{when}"}
    child = subprocess.run(
        [sys.executable, "-m", "tests.cellctl.ledger.kill_hook", "-c", CHILD, str(path), *map(str, model_files)],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert child.returncode == -signal.SIGKILL, child.stderr
    with Ledger.open(path) as book:
        box = Outbox(book)
        placed = [e.message() for e in box.pending() if e.event == "placed"]
        if when == "after":
            assert book.item("shirt-9").state is ItemState.PLACED
            assert [(m["item"], m["box"], m["box_set"]) for m in placed] == [("shirt-9", "B-4", 1)]
        else:
            assert book.item("shirt-9").state is ItemState.PLACING and placed == []
        assert box.fill().limit == 100  # still enabled after the restart
        book.recover()
        events = _events(box)
        assert events[0] == ("recorded", "shirt-9")
        assert events[1:] == ([("placed", "shirt-9")] if when == "after" else [("flagged", "shirt-9")])


def test_enabling_or_disabling_again_writes_nothing(ledger):
    from cellctl.ledger.database import observe_writes

    class Count:
        writes = 0

        def begun(self):
            Count.writes += 1

        def committing(self, token):
            pass

        def committed(self, token):
            pass

    box = Outbox(ledger)
    previous = observe_writes(Count())
    try:
        box.disable()  # a new ledger: disabled already
        box.enable(limit=5)
        box.enable(limit=5)
        box.disable()
        box.disable()
    finally:
        observe_writes(previous)
    assert Count.writes == 2
