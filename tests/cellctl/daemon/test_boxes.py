"""Box exchange: the real daemon on the simulated cell, with a rack of ONE box.

The first item is placed; the second finds every box given out, so the cell
stops with that item still on the belt (not in the pads) and ``status`` says
to ship the boxes and record the exchange; ``cellctl boxes exchange`` is
refused while the cell runs, accepted once it is Aborted; after Reset and
Start the waiting item goes into the emptied box, and the ledger names both
box sets.
"""

from __future__ import annotations


import pytest
import yaml

from cellctl.config.loader import load_yaml
from tests.cellctl.daemon.conftest import SimCell, cli_json as _json, start_production, wait_for as _wait

PLANT_SPEED = 2.0



@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    sim_cell = SimCell(tmp_path_factory.mktemp("sim-boxes"), speed=PLANT_SPEED)
    data = load_yaml(sim_cell.config)
    data["cycle"]["boxes"] = data["cycle"]["boxes"][:1]  # a rack of one box
    sim_cell.config.write_text(yaml.safe_dump(data, sort_keys=False))
    yield sim_cell
    sim_cell.close()


def _plant_item(cell, item_id: str) -> dict | None:
    return next((i for i in cell.sim.truth()["items"] if i["id"] == item_id), None)


def _feed(cell, item_id: str, cloth: int) -> None:
    cell.sim.post("/items", {"cloth": cloth, "id": item_id, "x_mm": -700.0, "y_mm": -1500.0, "theta_deg": 3.0})


def test_a_full_rack_stops_the_cell_before_the_pick_and_an_exchange_frees_it(cell, tmp_path, socket_folder):
    daemon = cell.daemon(tmp_path / "daemon", socket_folder)
    try:
        _run_the_rack(cell, daemon)
    except AssertionError as err:  # with what the cell said, to tell a slow host from a wrong cell
        raise AssertionError(f"{err}\nstatus: {daemon.cli('status', '--json').stdout[-3000:]}\n"
                             f"truth: {cell.sim.truth()['items']}\nlog:\n{daemon.log_text()[-6000:]}") from None
    finally:
        daemon.stop()


def _run_the_rack(cell, daemon) -> None:
    for step in (("mode", "production"), ("reset",)):
        assert _json(daemon.cli(*step, "--json", timeout_s=60))["outcome"] == "done"
    assert start_production(daemon)["outcome"] == "done"
    boxes = _json(daemon.cli("status", "--json"))["cycle"]["boxes"]
    assert boxes == {"box_set": 1, "total": 1, "in_use": 0, "free": ["box-01"]}

    refused = daemon.cli("boxes", "exchange", "--note", "too early")
    # "not Execute" (or Suspended, while the air pressure settles after Reset on a loaded host)
    assert refused.returncode == 1 and "only while the cell is Stopped, Idle, Aborted, Complete, not " in (
        refused.stdout + refused.stderr), refused.stdout + refused.stderr

    _feed(cell, "first", 2)
    first = _wait(lambda: (i := _plant_item(cell, "first")) and i["state"] in ("in_box", "in_reject") and i,
                  240.0, "the first item boxed")
    assert first["state"] == "in_box"

    _feed(cell, "second", 5)
    status = _wait(lambda: (s := _json(daemon.cli("status", "--json")))["state"] == "Aborted" and s,
                   240.0, "the cell stops for the full rack")
    assert "no free box left" in status["cycle"]["last_error"]
    assert any("Every box of box set 1 is given out (1 of 1)" in f["what"]
               and "cellctl boxes exchange --note TEXT" in f["do"] for f in status["attention"]), status["attention"]
    assert _plant_item(cell, "second")["state"] == "on_belt"  # not picked: the pads stay free

    cell.sim.delete("/items/first")  # the operator ships the full box
    result = _json(daemon.cli("boxes", "exchange", "--note", "set 1 shipped by the test", "--json"))
    assert result["outcome"] == "done"
    assert _json(daemon.cli("status", "--json"))["cycle"]["boxes"]["box_set"] == 2

    assert "`cellctl clear`, `cellctl reset` and `cellctl start`" in next(
        f["do"] for f in status["attention"] if "box set 1" in f["what"])
    for step in (("clear",), ("reset",)):
        assert _json(daemon.cli(*step, "--json", timeout_s=60))["outcome"] == "done"
    assert start_production(daemon)["outcome"] == "done"
    second = _wait(lambda: (i := _plant_item(cell, "second")) and i["state"] in ("in_box", "in_reject") and i,
                   240.0, "the second item boxed after the exchange")
    assert second["state"] == "in_box" and second["box"] == first["box"]

    from cellctl.daemon.client import ControlClient

    def placed_records():
        with ControlClient(daemon.socket_path) as client:
            records = client.call({"cmd": "items", "limit": 10})["items"]
        placed = [r for r in records if r["state"] == "placed"]
        return placed if len(placed) == 2 else None

    records = _wait(placed_records, 60.0, "both items placed in the ledger")
    assert [(r["box"], r["box_set"]) for r in records] == [("box-01", 1), ("box-01", 2)]
