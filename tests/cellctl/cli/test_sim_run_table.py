"""``cellctl sim run``'s per-item table in a pipe: its cells wrap, never cut."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from cellctl.cli import common, sim
from tests.cellctl.cli_run import run

LONG_BOX = "box-item-0123456789abcdef0123"
ITEM = SimpleNamespace(
    number=1, cloth=11, ledger_state="needs_attention", ledger_box=LONG_BOX, plant_state="in_reject",
    plant_box=None, ok=False, recognized_world=(-712.34, 12.56, 91.25), truth_world=(-712.88, 13.01, 90.75),
    pick_error_mm=0.71, pick_theta_error_deg=-0.5, cycle_time_plant_s=41.25)
SUMMARY = {"lux": 500.0, "placed_correctly": 0, "items": 1, "rejected": 0, "lost": 0, "duplicated": 0,
           "max_pick_error_mm": 0.71, "max_pick_theta_error_deg": 0.5, "items_per_hour_plant": 80.0,
           "ledger": "/tmp/sim/ledger.sqlite3", "all_where_they_belong": False}


@pytest.fixture
def fake_run(monkeypatch, tmp_path):
    """The simulation replaced by one finished item with long cells (the table is under test)."""
    targets = {
        sim.RUN_OPTIONS: lambda **options: SimpleNamespace(**options),
        sim.RUN_TARGET: lambda options, progress: SimpleNamespace(items=[ITEM], error="", summary=lambda: SUMMARY),
    }
    monkeypatch.setattr(sim, "load_object", targets.__getitem__)
    monkeypatch.setattr(common.console, "width", 80)  # what rich gives a pipe
    config = tmp_path / "cell.sim.yaml"
    config.write_text("{}\n")
    return config


def body_columns(table: str) -> list[str]:
    """Each column of the table's one body row, its wrapped lines joined again."""
    lines = table.splitlines()
    start = next(n for n, line in enumerate(lines) if line.startswith(("┡", "├")))
    rows = [line.split("│")[1:-1] for line in lines[start + 1:] if line.startswith("│")]
    return ["".join(cell.strip() for cell in column) for column in zip(*rows)]


def test_the_per_item_table_wraps_its_cells_at_80_columns(capsys, fake_run):
    code, out, _ = run(capsys, "sim", "run", "--items", "1", "--config", str(fake_run))
    assert code == 1  # the item is not where it belongs
    table = out.split("placed correctly")[0]
    assert "…" not in table and max(len(line) for line in table.splitlines()) <= 80
    columns = body_columns(table)
    assert columns[2].endswith("needs_attention") and columns[3] == LONG_BOX
    assert columns[5].replace(" ", "") == "-712.3,12.6,91.2" and columns[9] == "41.2"
