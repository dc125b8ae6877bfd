"""The operator takes an item away: off the belt, out of the pads, off the floor."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from sim_backends.plant import Plant
from sim_backends.plant.belt import Belt
from sim_backends.plant.items import REMOVED_BY_OPERATOR, Items
from sim_backends.plant.pneumatics import PAD_COUNT, Pneumatics


class PadsAt:
    """Four pads on a 60 mm square around ``centre`` (the arm's geometry is not under test)."""

    def __init__(self, centre) -> None:
        self.centre = np.array(centre, dtype=float)

    def pad_positions_world(self) -> np.ndarray:
        square = np.array([[-30, -30], [30, -30], [30, 30], [-30, 30]], dtype=float) + self.centre[:2]
        return np.column_stack([square, np.full(4, self.centre[2])])

    def step(self, dt_s, plant) -> None:
        return None


def _run(plant: Plant, seconds: float) -> None:
    plant.advance_to(plant.time_s + seconds + 1e-9)


@pytest.fixture
def plant() -> Plant:
    plant = Plant()
    plant.add("items", Items())
    plant.add("belt", Belt())
    plant.add("pneumatics", Pneumatics(pressure_bar=6.0))
    return plant


def _cloth():
    return SimpleNamespace(size_mm=(200.0, 150.0), thickness_mm=20.0)


def test_an_item_taken_off_the_running_belt_stays_listed_and_no_longer_moves(plant):
    item = plant.items.load(_cloth(), y_mm=-1000.0)
    plant.belt.command(run=True, speed_setpoint_mm_s=200.0, acceleration_mm_s2=1000.0)
    _run(plant, 0.5)
    moved_y = item.y_mm
    assert moved_y > -1000.0
    assert plant.remove_item(item.id) == "on_belt"
    _run(plant, 0.5)
    assert item.y_mm == moved_y and item.state == REMOVED_BY_OPERATOR
    assert item.history == ["on_belt", REMOVED_BY_OPERATOR]
    assert plant.items.on_belt() == [] and list(plant.items) == [item]
    assert not any(plant.belt.eyes.values())  # the photo-eyes no longer see it


def test_an_item_taken_out_of_the_pads_is_not_dropped_and_the_vacuum_switches_go_off(plant):
    item = plant.items.load(_cloth(), y_mm=0.0)
    plant.add("arm", PadsAt([-700.0, 0.0, item.top_z_mm - 2.0]))
    pneumatics = plant.pneumatics
    pneumatics.valve_open[:] = [True] * PAD_COUNT
    _run(plant, 0.3)
    assert item.state == "held" and all(pneumatics.vacuum_switch)
    plant.arm.centre[2] += 200.0  # lifted
    _run(plant, 0.1)
    assert item.state == "held" and item.z_mm > -100.0
    lifted = (item.x_mm, item.y_mm, item.z_mm)
    assert plant.remove_item(item.id) == "held"
    assert pneumatics.held_item is None
    # No seal any more: the vacuum decays with vacuum_decay_tau_s, from 70 kPa
    # to the 30 kPa switch-off level in τ·ln(70/30).
    off_after_s = pneumatics.vacuum_decay_tau_s * math.log(pneumatics.max_vacuum_kpa / pneumatics.vacuum_off_kpa)
    _run(plant, off_after_s + 0.01)
    assert not any(pneumatics.vacuum_switch)
    assert item.state == REMOVED_BY_OPERATOR  # not released into a box, onto the belt or the floor
    assert (item.x_mm, item.y_mm, item.z_mm) == lifted
    assert item.history == ["on_belt", "held", REMOVED_BY_OPERATOR]
    plant.arm.centre[2] -= 200.0  # back down where the item was: nothing to seal on
    _run(plant, 0.3)
    assert not any(pneumatics.sealed) and pneumatics.held_item is None


def test_a_fallen_item_can_be_picked_up_and_a_second_removal_changes_nothing(plant):
    item = plant.items.load(_cloth())
    item.set_state("fallen")
    assert plant.remove_item(item.id) == "fallen"
    assert plant.remove_item(item.id) == REMOVED_BY_OPERATOR
    assert item.history == ["on_belt", "fallen", REMOVED_BY_OPERATOR]


def test_an_unknown_item_is_a_key_error(plant):
    with pytest.raises(KeyError):
        plant.remove_item("item-9999")
    with pytest.raises(KeyError):
        Plant().remove_item("item-0001")  # a plant without items
