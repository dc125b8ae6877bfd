"""Box sets (schema v3): ``exchange_boxes`` starts a new set once the rack is shipped."""

from __future__ import annotations

import sqlite3

import pytest

from cellctl.ledger import ItemState, ItemTransitionError, Ledger
from cellctl.ledger import schema

from .conftest import run_to


def test_a_new_ledger_starts_with_box_set_1_and_places_record_their_set(ledger, model_files):
    assert ledger.box_set == 1 and ledger.boxes_in_use() == []
    run_to(ledger, "a", model_files, until="-")
    assert ledger.item("a").box == "B-1" and ledger.item("a").box_set == 1
    assert ledger.boxes_in_use() == ["B-1"]
    assert ledger.box_sets()[0] | {"started_at": None} == {"box_set": 1, "started_at": None,
                                                          "note": "first box set", "placed": 1}


def test_an_exchange_frees_the_boxes_and_keeps_the_old_records(ledger, model_files, ledger_path):
    run_to(ledger, "a", model_files, until="-")
    assert ledger.exchange_boxes("  set 1 shipped by Ana  ") == 2
    assert ledger.box_set == 2 and ledger.boxes_in_use() == []
    run_to(ledger, "b", model_files, until="-")
    assert (ledger.item("a").box_set, ledger.item("b").box_set) == (1, 2)
    assert ledger.boxes_in_use() == ["B-1"]
    ledger.close()
    with Ledger.open(ledger_path) as again:  # persisted: a restart does not hand out a used box
        assert again.box_set == 2 and again.boxes_in_use() == ["B-1"]
        assert [(b["box_set"], b["note"], b["placed"]) for b in again.box_sets()] == [
            (1, "first box set", 1), (2, "set 1 shipped by Ana", 1)]


@pytest.mark.parametrize("until", ["pick", "place"])
def test_no_exchange_while_an_item_is_in_the_pads_or_on_its_way_to_a_box(ledger, model_files, until):
    run_to(ledger, "held-1", model_files, until=until)
    with pytest.raises(ItemTransitionError, match=r"held-1 \((picking|placing)\) is in the pads or on its way"):
        ledger.exchange_boxes("shipped")
    assert ledger.box_set == 1


def test_an_exchange_needs_a_note(ledger):
    with pytest.raises(ItemTransitionError, match="needs a note"):
        ledger.exchange_boxes("   ")
    assert ledger.box_set == 1


def test_a_flagged_item_does_not_block_the_exchange(ledger, model_files):
    run_to(ledger, "f", model_files, until="place")
    ledger.mark_attention("f", "vacuum lost over the box", step="place")
    assert ledger.item("f").state is ItemState.NEEDS_ATTENTION
    assert ledger.exchange_boxes("shipped; f checked by hand") == 2


def test_a_v2_ledger_migrates_its_boxed_items_into_set_1(ledger_path):
    raw = sqlite3.connect(ledger_path, isolation_level=None)
    raw.execute(f"PRAGMA application_id={schema.APPLICATION_ID}")
    raw.executescript(schema.MIGRATIONS[0])
    raw.executescript(schema.MIGRATIONS[1])
    raw.execute("INSERT INTO meta(key, value) VALUES ('created_at', '2026-01-02T03:04:05.000Z')")
    raw.execute("INSERT INTO items(item_id, state, arrived_at, updated_at, box) VALUES ('old', 'placed', 't', 't', 'B-7')")
    raw.execute("PRAGMA user_version=2")
    raw.close()
    with Ledger.open(ledger_path) as book:
        assert book.schema_version == schema.SCHEMA_VERSION
        assert book.item("old").box_set == 1 and book.boxes_in_use() == ["B-7"]
        assert book.box_sets()[0]["started_at"] == "2026-01-02T03:04:05.000Z"
