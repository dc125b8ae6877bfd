"""The ledger: durability settings, lifecycle, idempotence, recovery, bad files."""

from __future__ import annotations

import hashlib
import sqlite3
import threading
from pathlib import Path

import pytest

from cellctl.errors import InputError
from cellctl.ledger import ItemState, ItemTransitionError, Ledger, LedgerError, sha256_file
from cellctl.ledger import schema
from cellctl.supervisor.packml import PackMLMachine, State

from .conftest import run_to

I = ItemState


def test_wal_full_sync_and_identity(ledger, ledger_path):
    assert ledger.journal_mode == "wal"
    assert ledger.synchronous == 2  # FULL
    assert ledger.schema_version == schema.SCHEMA_VERSION
    raw = sqlite3.connect(ledger_path)
    try:
        assert raw.execute("PRAGMA application_id").fetchone()[0] == schema.APPLICATION_ID
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"  # persistent in the file
    finally:
        raw.close()
    assert ledger.integrity_check() == "ok"


def test_a_full_cycle_records_everything(ledger, model_files):
    run_to(ledger, "shirt-1", model_files, until="-")
    item = ledger.item("shirt-1")
    assert item.state is I.PLACED and item.box == "B-1" and item.finished_at is not None
    assert item.photo_sha256 == hashlib.sha256(model_files[0].read_bytes()).hexdigest()
    assert item.model_sha256 == sha256_file(model_files[1])
    assert (item.pose.x_mm, item.pose.z_mm, item.pose.theta_deg, item.pose.fitness) == (1.5, 683.0, 12.0, 0.91)
    events = ledger.item_events("shirt-1")
    assert [e["to_state"] for e in events] == [
        "arrived", "modelled", "at_pick", "recognized", "picking", "held", "placing", "placed"]
    assert all(a["to_state"] == b["from_state"] for a, b in zip(events, events[1:]))
    steps = ledger.steps("shirt-1")
    assert [(s.step, s.outcome) for s in steps] == [
        ("model", "ok"), ("index", "ok"), ("recognize", "ok"), ("pick", "ok"), ("place", "ok")]
    assert all(s.started_at <= s.finished_at for s in steps)


def test_each_step_is_committed_before_it_returns(ledger, ledger_path, model_files):
    run_to(ledger, "shirt-2", model_files, until="pick")
    # A second connection (another process would see the same) sees the open step.
    other = sqlite3.connect(ledger_path)
    try:
        state, = other.execute("SELECT state FROM items WHERE item_id='shirt-2'").fetchone()
        open_steps = other.execute("SELECT step FROM steps WHERE item_id='shirt-2' AND finished_at IS NULL").fetchall()
    finally:
        other.close()
    assert state == "picking" and open_steps == [("pick",)]


def test_refused_transitions(ledger, model_files):
    ledger.add_item("a")
    with pytest.raises(ItemTransitionError, match="step pick needs state recognized, item is arrived"):
        ledger.begin_step("a", "pick")
    with pytest.raises(ItemTransitionError, match="record the model before ending the model step"):
        ledger.begin_step("a", "model")
        ledger.end_step("a", "model", ok=True)
    with pytest.raises(ItemTransitionError, match="cannot begin index while model is still open"):
        ledger.begin_step("a", "index")
    with pytest.raises(ItemTransitionError, match="unknown step 'fly'"):
        ledger.begin_step("a", "fly")
    with pytest.raises(ItemTransitionError, match="unknown item 'nope'"):
        ledger.begin_step("nope", "model")
    run_to(ledger, "b", model_files, until="recognize")
    with pytest.raises(ItemTransitionError, match="no recognition with found=true"):
        ledger.end_step("b", "recognize", ok=True)
    ledger.record_recognition("b", x_mm=0, y_mm=0, z_mm=685, theta_deg=0, fitness=0.9, found=True)
    ledger.end_step("b", "recognize", ok=True)
    ledger.begin_step("b", "pick")
    ledger.end_step("b", "pick", ok=True)
    with pytest.raises(ItemTransitionError, match="step place needs the box"):
        ledger.begin_step("b", "place")
    with pytest.raises(InputError, match="finite numbers"):
        ledger.record_recognition("b", x_mm=float("nan"), y_mm=0, z_mm=0, theta_deg=0, fitness=0, found=False)
    assert ledger.item("a").state is I.ARRIVED and ledger.item("b").state is I.HELD


def test_a_failed_pick_goes_back_to_recognition_and_counts_attempts(ledger, model_files):
    run_to(ledger, "c", model_files, until="pick")
    assert ledger.end_step("c", "pick", ok=False, detail="vacuum not confirmed on pad 3").state is I.AT_PICK
    ledger.begin_step("c", "recognize")
    ledger.record_recognition("c", x_mm=0, y_mm=0, z_mm=685, theta_deg=0, fitness=0.8, found=True)
    ledger.end_step("c", "recognize", ok=True)
    assert ledger.begin_step("c", "pick").attempt == 2
    assert ledger.end_step("c", "pick", ok=False).state is I.AT_PICK
    rejected = ledger.reject("c", "vacuum not confirmed after 2 attempts")
    assert rejected.state is I.REJECTED and rejected.reject_reason.startswith("vacuum")
    with pytest.raises(ItemTransitionError, match="rejected -> needs_attention refused"):
        ledger.mark_attention("c", "too late")


def test_a_failed_release_needs_attention_with_the_box(ledger, model_files):
    run_to(ledger, "d", model_files, until="place")
    item = ledger.end_step("d", "place", ok=False, detail="release not confirmed")
    assert item.state is I.NEEDS_ATTENTION and item.attention_step == "place"
    assert "box B-1" in item.attention_check and item.attention_reason == "release not confirmed"
    assert ledger.resolve("d", "placed", "found in box B-1").state is I.PLACED


def test_operations_are_idempotent_and_never_duplicate(ledger, model_files):
    first = ledger.add_item("e")
    assert ledger.add_item("e") == first
    assert len(ledger.items()) == 1
    ledger.begin_step("e", "model")
    assert ledger.begin_step("e", "model").attempt == 1
    photo, model = model_files
    ledger.record_model("e", photo_path=photo, model_path=model)
    ledger.record_model("e", photo_path=photo, model_path=model)
    with pytest.raises(ItemTransitionError, match="already has a different model"):
        ledger.record_model("e", photo_path=model, model_path=photo)
    ledger.end_step("e", "model", ok=True)
    assert ledger.end_step("e", "model", ok=True).state is I.MODELLED
    assert len(ledger.steps("e")) == 1
    assert len(ledger.item_events("e")) == 2
    ledger.reject("e", "torn bag")
    assert ledger.reject("e", "torn bag").state is I.REJECTED
    assert len(ledger.item_events("e")) == 3


def test_generated_ids_are_unique_and_concurrent_writers_do_not_collide(ledger):
    ids: list[str] = []
    lock = threading.Lock()

    def writer():
        for _ in range(25):
            record = ledger.add_item()
            with lock:
                ids.append(record.item_id)

    threads = [threading.Thread(target=writer, name=f"writer-{n}") for n in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert len(set(ids)) == 100
    assert sorted(r.item_id for r in ledger.items()) == sorted(ids)
    assert [r.item_id for r in ledger.items(limit=3)] == [r.item_id for r in ledger.items()][-3:]


def test_recover_marks_mid_cycle_items_exactly_once(ledger_path, model_files):
    with Ledger.open(ledger_path) as book:
        run_to(book, "done", model_files, until="-")
        run_to(book, "picking", model_files, until="pick")
        run_to(book, "placing", model_files, until="place")
        run_to(book, "held", model_files, until="place")
        book.end_step("held", "place", ok=False)  # already needs attention before the restart
        book.add_item("waiting")
        run_to(book, "rejected", model_files, until="recognize")
        book.reject("rejected", "not found")
    with Ledger.open(ledger_path) as book:
        marked = {r.item_id: r for r in book.recover()}
        assert set(marked) == {"picking", "placing", "waiting"}
        assert marked["picking"].attention_step == "pick"
        assert "suction pads or on the belt" in marked["picking"].attention_check
        assert marked["placing"].attention_step == "place" and "box B-1" in marked["placing"].attention_check
        assert marked["waiting"].attention_step == "arrived"
        assert marked["picking"].attention_reason == "controller restarted during step pick"
        assert [s.outcome for s in book.steps("picking")][-1] == "interrupted"
        assert book.recover() == []
    with Ledger.open(ledger_path) as book:
        assert book.recover() == []
        states = {r.item_id: r.state for r in book.items()}
        assert states == {"done": I.PLACED, "picking": I.NEEDS_ATTENTION, "placing": I.NEEDS_ATTENTION,
                          "held": I.NEEDS_ATTENTION, "waiting": I.NEEDS_ATTENTION, "rejected": I.REJECTED}
        attention_events = [e for e in book.item_events("picking") if e["to_state"] == "needs_attention"]
        assert len(attention_events) == 1
        assert book.integrity_check() == "ok"


def test_every_machine_transition_is_recorded(ledger):
    machine = PackMLMachine()
    machine.add_listener(ledger.record_transition)
    machine.command("reset")
    machine.state_complete(State.RESETTING)
    machine.set_mode("maintenance")
    machine.command("abort", source="interlock", reason="E-stop chain open")
    rows = ledger.transitions()
    assert [(r["from_name"], r["to_name"], r["command"]) for r in rows] == [
        ("Stopped", "Resetting", "Reset"), ("Resetting", "Idle", None), ("Idle", "Idle", None),
        ("Idle", "Aborting", "Abort")]
    assert rows[-1]["to_state"] == 8 and rows[-1]["reason"] == "E-stop chain open"
    assert rows[-1]["unit_mode"] == "Maintenance" and rows[-1]["session_id"] == ledger.session_id
    assert [r["sequence"] for r in ledger.transitions(limit=2)] == [3, 4]


def test_one_writer_at_a_time_readers_welcome(ledger, ledger_path):
    ledger.add_item("f")
    with pytest.raises(LedgerError, match=rf"ledger in use by pid \d+"):
        Ledger.open(ledger_path)
    with Ledger.open(ledger_path, readonly=True) as reader:
        assert [r.item_id for r in reader.items()] == ["f"]
        with pytest.raises(LedgerError, match="opened read-only"):
            reader.add_item("g")


def test_migrates_a_v1_file_keeping_its_records(ledger_path):
    raw = sqlite3.connect(ledger_path, isolation_level=None)
    raw.execute(f"PRAGMA application_id={schema.APPLICATION_ID}")
    raw.executescript(schema.MIGRATIONS[0])
    raw.execute("INSERT INTO items(item_id, state, arrived_at, updated_at) VALUES ('old', 'held', 't0', 't0')")
    raw.execute("PRAGMA user_version=1")
    raw.close()
    with pytest.raises(LedgerError, match=f"schema v1 is older than v{schema.SCHEMA_VERSION}; start the controller once"):
        Ledger.open(ledger_path, readonly=True)
    with Ledger.open(ledger_path) as book:
        assert book.schema_version == schema.SCHEMA_VERSION and book.session_id == 1
        assert book.item("old").state is I.HELD
        assert [r.attention_step for r in book.recover()] == ["held"]
        assert book.box_set == 1 and [b["box_set"] for b in book.box_sets()] == [1]  # v3: the first box set


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _foreign(path: Path) -> None:
    raw = sqlite3.connect(path)
    raw.execute("CREATE TABLE invoices(id INTEGER PRIMARY KEY, total REAL)")
    raw.execute("INSERT INTO invoices(total) VALUES (12.5)")
    raw.commit()
    raw.close()


def _newer(path: Path) -> None:
    Ledger.open(path).close()
    raw = sqlite3.connect(path)
    raw.execute(f"PRAGMA user_version={schema.SCHEMA_VERSION + 1}")
    raw.close()


def _damaged(path: Path) -> None:
    with Ledger.open(path) as book:
        for n in range(120):
            book.add_item(f"item-{n:04d}-" + "x" * 60)
    # Checkpointed into the main file by the close; now overwrite pages 2-4.
    data = bytearray(path.read_bytes())
    page = 4096
    assert len(data) >= 6 * page
    data[page: 4 * page] = b"\xa5" * (3 * page)
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("make, message", [
    (lambda p: p.write_bytes(b"this is not a database\n" * 40), "not an SQLite database"),
    (_foreign, "not a cellctl ledger"),
    (_newer, "is newer than this cellctl knows"),
    (_damaged, "corrupt"),
], ids=["garbage", "foreign", "newer", "damaged"])
def test_bad_files_are_refused_and_left_untouched(ledger_path, make, message):
    make(ledger_path)
    before = _digest(ledger_path)
    for readonly in (False, True):
        with pytest.raises(LedgerError, match=message) as info:
            Ledger.open(ledger_path, readonly=readonly)
        assert "\n" not in str(info.value) and info.value.exit_code == 2
    assert _digest(ledger_path) == before


def test_a_new_ledger_gets_its_folder(tmp_path):
    with Ledger.open(tmp_path / "var" / "cell" / "ledger.sqlite3") as book:
        assert book.add_item("a").state is ItemState.ARRIVED


def test_missing_file_for_readers(tmp_path):
    with pytest.raises(LedgerError, match="no ledger there"):
        Ledger.open(tmp_path / "none.sqlite3", readonly=True)
    with pytest.raises(InputError, match="cannot read for hashing"):
        sha256_file(tmp_path / "none.png")


def test_the_recorder_commits_transitions_in_order_from_its_thread(ledger):
    from cellctl.ledger.recorder import TransitionRecorder

    machine = PackMLMachine(initial=State.IDLE)
    threads = []
    original = ledger.record_transition

    def spy(transition):
        threads.append(threading.current_thread().name)
        original(transition)

    ledger.record_transition = spy
    with TransitionRecorder(ledger) as recorder:
        machine.add_listener(recorder)
        for _ in range(20):
            machine.command("start")
            machine.state_complete(State.STARTING)
            machine.command("stop")
            machine.state_complete(State.STOPPING)
            machine.command("reset")
            machine.state_complete(State.RESETTING)
    assert recorder.recorded == 120 and recorder.failures == 0
    assert [r["sequence"] for r in ledger.transitions()] == list(range(1, 121))
    assert set(threads) == {"cellctl-ledger-transitions"}
