"""The put-back station of the cell configuration: one of the boxes, checked at
load, handed to the cycle, never given to an item."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from cellctl.cell.settings import box_assigner, cycle_settings
from cellctl.config.cell import BoxConfig, CycleConfig

BOXES = [BoxConfig(name=name, x_mm=-250.0 + 90 * n, y_mm=700.0, z_mm=-100.0)
         for n, name in enumerate(("box-01", "box-02", "tray"))]


def test_the_station_reaches_the_cycle_and_is_never_an_items_box():
    cycle = CycleConfig(boxes=BOXES, put_back_station="tray")
    assert cycle_settings(cycle).put_back_station == "tray"
    boxes = box_assigner(cycle)
    assert [boxes("item-a"), boxes("item-b")] == ["box-01", "box-02"]
    with pytest.raises(Exception, match="no free box left for item item-c"):
        boxes("item-c")  # the tray is not the third box
    assert cycle_settings(CycleConfig(boxes=BOXES)).put_back_station is None
    assert box_assigner(CycleConfig(boxes=BOXES)).free() == ["box-01", "box-02", "tray"]


@pytest.mark.parametrize("station, orders, message", [
    ("bin", {}, "put_back_station: 'bin' is not one of boxes (box-01, box-02, tray)"),
    ("tray", {"item-7": "tray"}, "put_back_station: 'tray' is an order's box; keep it for put-backs"),
])
def test_a_station_that_is_no_free_box_is_a_config_error(station, orders, message):
    with pytest.raises(ValidationError, match=message.replace("(", r"\(").replace(")", r"\)")):
        CycleConfig(boxes=BOXES, put_back_station=station, orders=orders)
