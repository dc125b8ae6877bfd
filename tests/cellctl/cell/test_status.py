"""The status parts of the cell controller an operator reads: the cycle's item
and step, a cycle error cleared once it no longer holds, and the cause of an
abort attributed to the event that caused it (a door trip after a cycle
failure is a door trip).  A dry-run controller on a real PackML machine and
ledger; the cycle worker is a stand-in with its two figures (last_error,
items_done), as the real one sets them."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from cellctl.cell.controller import CellController
from cellctl.daemon.attention import operator_attention
from cellctl.ledger import Ledger
from cellctl.supervisor.packml import Command, State


@pytest.fixture
def cell(tmp_path):
    controller = CellController(None, None, cycle=False)
    controller.worker = SimpleNamespace(last_error="", items_done=0, stop=lambda timeout_s: None)
    yield controller
    controller.close()


def _cycle_fails(cell, reason: str) -> None:
    """What CycleWorker._fail does: the error, then Abort from the cycle."""
    cell.worker.last_error = reason
    cell.machine.command(Command.ABORT, source="cycle", reason=reason)
    cell.tick()  # Aborting -> Aborted (no stop to confirm in a dry run)


def test_the_last_cycle_error_is_cleared_once_an_item_is_finished_after_it(cell):
    cell.worker.items_done = 3
    _cycle_fails(cell, "pick failed: no vacuum on pad 2")
    assert cell.cycle_error() == "pick failed: no vacuum on pad 2"
    cell.machine.command(Command.CLEAR, source="api")
    cell.tick()
    assert cell.cycle_error() == "pick failed: no vacuum on pad 2"  # nothing picked since
    cell.worker.items_done = 4  # the next item went into its box
    assert cell.cycle_error() == ""


def test_a_door_trip_after_a_cycle_failure_is_not_blamed_on_the_cycle(cell):
    _cycle_fails(cell, "pick failed: no vacuum on pad 2")
    first = operator_attention(cell)
    assert first[0]["what"].startswith("The pick cycle failed and the cell stopped at once (Aborted): pick failed")
    cell.machine.command(Command.CLEAR, source="api")
    cell.tick()
    cell.machine.command(Command.ABORT, source="interlock", reason="door opened")
    cell.tick()
    assert cell.machine.state is State.ABORTED
    what = [finding["what"] for finding in operator_attention(cell)]
    assert what == ["The cell stopped at once (Aborted): door opened."]


def test_cycle_status_names_the_item_and_its_step(cell, tmp_path):
    cell.ledger = Ledger.open(tmp_path / "ledger.sqlite")
    cell.mode = "cell"  # the cycle's figures are reported in cell mode only
    assert cell.cycle_status()["item"] is None and cell.cycle_status()["step"] is None
    cell.ledger.add_item("item-aaaa")
    cell.ledger.begin_step("item-aaaa", "model")
    status = cell.cycle_status()
    assert (status["item"], status["step"]) == ("item-aaaa", "model")
