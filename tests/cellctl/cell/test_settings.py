"""The one cycle configuration -> the supervisor's cycle settings; box assignment."""

from __future__ import annotations

import pytest

from cellctl.cell.settings import BoxAssigner, cycle_settings
from cellctl.config.cell import CycleConfig, load_cell_config
from cellctl.errors import ConfigError, SupervisorError


def test_supervisor_settings_follow_the_cell_cycle_section():
    cycle = CycleConfig(model_station_y_mm=-1000, pick_station_y_mm=200, belt_speed_mm_s=400, pick_retries=0,
                        servo_tolerance_mm=1.5, servo_tolerance_deg=0.5, servo_max_iterations=6,
                        vacuum_timeout_s=0.7, release_timeout_s=0.9, blow_off_s=0.2)
    settings = cycle_settings(cycle)
    assert settings.model_to_pick_mm == pytest.approx(1200.0)
    assert settings.index_speed_mm_s == 400
    assert settings.index_timeout_s == pytest.approx(2 * 1200 / 400 + 5)
    assert settings.max_pick_attempts == 1
    assert (settings.correction_tolerance_mm, settings.correction_tolerance_deg, settings.max_recognitions) == (1.5, 0.5, 6)
    assert (settings.vacuum_timeout_s, settings.release_timeout_s, settings.blow_off_s) == (0.7, 0.9, 0.2)


def test_a_pick_station_upstream_of_the_model_station_is_a_config_error():
    with pytest.raises(ConfigError, match="pick_station_y_mm .* must lie downstream"):
        cycle_settings(CycleConfig(model_station_y_mm=0, pick_station_y_mm=-900))


def test_boxes_come_from_the_orders_first_then_in_order_and_stay_with_the_item():
    boxes = BoxAssigner(["a", "b", "c"], orders={"x": "b"}, taken=["a"])
    assert boxes("y") == "c"  # a is taken (a restart), b is x's order
    assert boxes("x") == "b"
    assert boxes("y") == "c"
    with pytest.raises(SupervisorError, match="no free box left for item z"):
        boxes("z")


def test_an_order_for_an_unknown_box_is_refused():
    with pytest.raises(ConfigError, match="cycle.orders: unknown box"):
        BoxAssigner(["a"], orders={"x": "nope"})


def test_the_simulated_cell_config_has_a_box_for_each_of_the_twelve_cloths():
    config = load_cell_config("config/cell.sim.yaml")
    names = [b.name for b in config.cycle.boxes]
    assert len(names) == len(set(names)) == 12
    assert cycle_settings(config.cycle).model_to_pick_mm == pytest.approx(900.0)


def test_the_check_before_a_pick_reserves_no_box():
    boxes = BoxAssigner(["b1", "b2"], orders={"vip": "b2"})
    boxes.check_free("x")  # checked, then rejected at the pick: no box taken
    assert boxes.free() == ["b1"]
    assert boxes("y") == "b1"
    boxes.check_free("y")  # it has its box
    boxes.check_free("vip")  # its order's box
    with pytest.raises(SupervisorError, match="no free box left for item z .*cellctl boxes exchange"):
        boxes.check_free("z")
    boxes.exchange(taken=["b1"])  # a box a flagged item of the new set may be in stays given
    assert boxes.free() == [] and boxes("vip") == "b2"
