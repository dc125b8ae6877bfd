"""The crash-test hook (tests/cellctl/ledger/kill_hook.py, on the write
observer point of cellctl.ledger.database): a controller SIGKILLed at its
N-th write, before or after COMMIT, leaves an intact ledger that holds exactly
the writes before N (before) or up to N (after); ``recover()`` then tells the
operator what happened to the item.

The child process runs one item's whole life (the cycle's ledger calls, in
the order of cellctl/supervisor/cycle.py); the parent replays the same calls
in-process to know the state each write leaves.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from cellctl.ledger import ItemState, Ledger, schema
from cellctl.ledger import database
from cellctl.ledger.lifecycle import STEP_OF_STATE
from tests.cellctl.ledger import kill_hook

REPO = Path(__file__).resolve().parents[3]
UNDER_THE_HOOK = [sys.executable, "-m", "tests.cellctl.ledger.kill_hook"]

ITEM = "shirt-7"
# (method, args) of one item's life: what PickCycle calls, in order.
LIFE: list[tuple[str, list, dict]] = [
    ("add_item", [ITEM], {}),
    ("begin_step", [ITEM, "model"], {}),
    ("record_model", [ITEM], {"photo_path": "PHOTO", "model_path": "MODEL"}),
    ("end_step", [ITEM, "model"], {"ok": True}),
    ("begin_step", [ITEM, "index"], {}),
    ("end_step", [ITEM, "index"], {"ok": True, "detail": "moved 1200.0 mm"}),
    ("begin_step", [ITEM, "recognize"], {}),
    ("record_recognition", [ITEM], {"x_mm": 4.0, "y_mm": -3.0, "z_mm": 683.0, "theta_deg": 6.0,
                                    "fitness": 0.9, "found": True}),
    ("record_recognition", [ITEM], {"x_mm": 0.5, "y_mm": 0.2, "z_mm": 683.0, "theta_deg": 0.3,
                                    "fitness": 0.93, "found": True}),
    ("end_step", [ITEM, "recognize"], {"ok": True}),
    ("begin_step", [ITEM, "pick"], {}),
    ("end_step", [ITEM, "pick"], {"ok": True}),
    ("begin_step", [ITEM, "place"], {"box": "box-3"}),
    ("end_step", [ITEM, "place"], {"ok": True}),
]
# Writes of Ledger.open() on a fresh file and the controller's recover() at start-up.
OPENING = ["migrate"] * schema.SCHEMA_VERSION + ["session_start", "recover"]

CHILD = r"""
import json, sys
from cellctl.ledger import Ledger
path, photo, model, life = sys.argv[1], sys.argv[2], sys.argv[3], json.loads(sys.argv[4])
files = {"PHOTO": photo, "MODEL": model}
book = Ledger.open(path)
book.recover()
for method, args, kwargs in life:
    getattr(book, method)(*args, **{k: files.get(v, v) if isinstance(v, str) else v for k, v in kwargs.items()})
book.close()
print("lived", flush=True)
"""


def _files(folder: Path) -> tuple[Path, Path]:
    photo, model = folder / "item.png", folder / "item.npz"
    photo.write_bytes(b"\x89PNG photo")
    model.write_bytes(b"PK model")
    return photo, model


def _run_child(folder: Path, kill_at: str | None) -> tuple[subprocess.CompletedProcess, list[dict]]:
    photo, model = _files(folder)
    trace = folder / "trace.jsonl"
    env = {k: v for k, v in os.environ.items() if not k.startswith("CELLCTL_")}
    env.update(CELLCTL_LEDGER_TRACE=str(trace))
    if kill_at is not None:
        env["CELLCTL_LEDGER_KILL_AT"] = kill_at
    done = subprocess.run([*UNDER_THE_HOOK, "-c", CHILD, str(folder / "ledger.sqlite3"), str(photo), str(model),
                           json.dumps(LIFE)], cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    lines = [json.loads(line) for line in trace.read_text().splitlines()] if trace.exists() else []
    return done, lines


def _reference_states(folder: Path) -> list[tuple[ItemState | None, str | None]]:
    """(state, open step) of the item after 0, 1, 2, ... calls of LIFE, replayed here."""
    folder.mkdir()
    photo, model = _files(folder)
    files = {"PHOTO": photo, "MODEL": model}
    states: list[tuple[ItemState | None, str | None]] = [(None, None)]
    with Ledger.open(folder / "reference.sqlite3") as book:
        for method, args, kwargs in LIFE:
            getattr(book, method)(*args, **{k: files.get(v, v) if isinstance(v, str) else v
                                            for k, v in kwargs.items()})
            record = book.item(ITEM)
            states.append((record.state, record.current_step))
    return states


def test_the_trace_names_every_write_point(tmp_path):
    done, trace = _run_child(tmp_path, None)
    assert done.returncode == 0 and "lived" in done.stdout, done.stderr
    assert [line["n"] for line in trace] == list(range(1, len(OPENING) + len(LIFE) + 1))
    assert [line["method"] for line in trace] == OPENING + [method for method, _, _ in LIFE]
    life = trace[len(OPENING):]
    assert [line["step"] for line in life] == [args[1] if m.endswith("_step") else None for m, args, _ in LIFE]
    assert {line["item"] for line in life} == {ITEM}
    assert {line["pid"] for line in trace} == {trace[0]["pid"]} and trace[0]["pid"] != os.getpid()


@pytest.mark.parametrize("when", ["before", "after"])
def test_sigkill_at_every_write_leaves_exactly_the_committed_writes(tmp_path, when):
    reference = _reference_states(tmp_path / "reference")
    writes = len(OPENING) + len(LIFE)
    for n in range(1, writes + 1):
        folder = tmp_path / f"{when}-{n:02d}"
        folder.mkdir()
        done, trace = _run_child(folder, f"{n}:{when}")
        assert done.returncode == -signal.SIGKILL, (n, done.stdout, done.stderr)
        assert trace[-1]["n"] == n  # it died at write n, not later
        committed_calls = max(0, n - len(OPENING) - (1 if when == "before" else 0))
        state, open_step = reference[committed_calls]
        with Ledger.open(folder / "ledger.sqlite3") as book:  # the restart
            assert book.integrity_check() == "ok", n
            items = book.items()
            assert [r.item_id for r in items] == ([ITEM] if state is not None else []), n
            if state is None:
                continue
            record = items[0]
            assert (record.state, record.current_step) == (state, open_step), n
            marked = book.recover()
            after = book.item(ITEM)
            assert after.current_step is None  # nothing stuck mid-step
            if state.is_final:
                assert marked == [] and after.state is state
            else:
                # The operator sees where the controller died: the open step, or the state it rested in.
                assert [r.item_id for r in marked] == [ITEM]
                assert after.state is ItemState.NEEDS_ATTENTION
                assert after.attention_step == (open_step or STEP_OF_STATE[state])
                assert after.attention_reason.startswith("controller restarted")
                assert after.attention_check
        with Ledger.open(folder / "ledger.sqlite3") as book:  # a second restart marks nobody again
            assert book.recover() == [] and book.integrity_check() == "ok"
            assert len(book.items()) == 1


def test_kill_by_method_and_step_is_stable_against_earlier_writes(tmp_path):
    # The 2nd recognition of the life, whatever came before it.
    done, trace = _run_child(tmp_path, "record_recognition#2:after")
    assert done.returncode == -signal.SIGKILL
    assert trace[-1]["method"] == "record_recognition"
    with Ledger.open(tmp_path / "ledger.sqlite3") as book:
        assert [r.iteration for r in book.recognitions(ITEM)] == [1, 2]
        assert book.item(ITEM).current_step == "recognize"


def test_kill_at_the_first_place_before_commit_keeps_the_item_held(tmp_path):
    done, trace = _run_child(tmp_path, "begin_step/place:before")
    assert done.returncode == -signal.SIGKILL
    assert (trace[-1]["method"], trace[-1]["step"]) == ("begin_step", "place")
    with Ledger.open(tmp_path / "ledger.sqlite3") as book:
        record = book.item(ITEM)
        assert record.state is ItemState.HELD and record.box is None  # the box choice was not committed
        [marked] = book.recover()
        assert marked.attention_step == "held" and "suction pads" in marked.attention_check


@pytest.mark.parametrize("value", ["0:before", "3:during", "x-y:after", "begin_step#0:before", ":after"])
def test_a_malformed_kill_point_is_a_one_line_error(value):
    with pytest.raises(ValueError, match="CELLCTL_LEDGER_KILL_AT") as caught:
        kill_hook.install_from_environment({"CELLCTL_LEDGER_KILL_AT": value})
    assert "\n" not in str(caught.value)
    assert database.observe_writes(None) is None  # nothing was installed


def test_the_launcher_refuses_a_malformed_kill_point_before_the_program_runs(tmp_path):
    env = {**os.environ, "CELLCTL_LEDGER_KILL_AT": "3:during"}
    done = subprocess.run([*UNDER_THE_HOOK, "-m", "cellctl", "--help"],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=60)
    assert done.returncode == 1 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [
        "kill_hook: CELLCTL_LEDGER_KILL_AT='3:during': expected N:before, N:after or METHOD[/STEP][#K]:before|after"]


def test_production_code_reads_none_of_the_hook_variables(tmp_path, monkeypatch):
    monkeypatch.setenv("CELLCTL_TEST_HOOKS", "1")
    monkeypatch.setenv("CELLCTL_LEDGER_KILL_AT", "1:before")
    monkeypatch.setenv("CELLCTL_LEDGER_TRACE", str(tmp_path / "trace.jsonl"))
    with Ledger.open(tmp_path / "ledger.sqlite3") as book:  # would die at its first write
        book.add_item("a")
        assert book.item("a").state is ItemState.ARRIVED
    assert not (tmp_path / "trace.jsonl").exists()


def test_the_write_observer_sees_begun_committing_committed_and_nothing_of_a_rolled_back_write(ledger):
    seen: list[str] = []

    class Observer:
        def begun(self):
            seen.append("begun")
            return len(seen)

        def committing(self, token):
            seen.append(f"committing {token}")

        def committed(self, token):
            seen.append(f"committed {token}")

    assert database.observe_writes(Observer()) is None
    try:
        ledger.add_item("a")
        with pytest.raises(Exception, match="unknown step"):
            ledger.begin_step("a", "fly")  # refused before its transaction
        with pytest.raises(Exception, match="needs state"):
            ledger.begin_step("a", "pick")  # refused inside it: rolled back
    finally:
        database.observe_writes(None)
    assert seen == ["begun", "committing 1", "committed 1", "begun"]
