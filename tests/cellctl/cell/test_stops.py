"""Stops that are confirmed, on the real simulated devices (``sim_backends.serve.start_cell``
in this process: conveyor and coupler over Modbus TCP, the drives over CANopen on SLCAN),
with the failures injected by the plant's fault injector.

Each test ends in the confirmed state, or in a failure that ``status`` shows, that is
retried and escalated -- never in a silent one.  Each prints the time from the injected
failure to what ``status`` said and to the confirmation (``pytest -s``; the table in
docs/reliability.md quotes it).
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest
import yaml

from cellctl.cell.build import CellOptions, build_cell
from cellctl.config.cell import load_cell_config
from cellctl.daemon.controller import ApiController
from cellctl.supervisor.packml import State
from drivers.io.config import DEFAULT_OUTPUTS
from sim_backends.harness.configs import RELAXED_TIMEOUTS
from tests.cellctl.daemon.conftest import wait_for

REPO = Path(__file__).resolve().parents[3]

pytestmark = pytest.mark.timeout(180)


@pytest.fixture
def rig(tmp_path):
    """The simulated devices (no cameras) and a devices-only cell on them, drives enabled, Idle.

    The coupler has an STO request output (coil 10), so an unconfirmed quick stop escalates."""
    from sim_backends.serve import start_cell

    data = yaml.safe_load((REPO / "config" / "cell.sim.yaml").read_text())
    data["sim"]["items"] = []
    data["cameras"]["calibration"] = str(REPO / "config" / "cameras.yaml")
    data["arm_file"] = str(REPO / "config" / "arm.yaml")
    data["io"]["outputs"] = {**DEFAULT_OUTPUTS, "sto_request": 10}
    # The plant shares this process (and a loaded 2-core CI machine): the link timeouts of sim run.
    for key, values in RELAXED_TIMEOUTS.items():
        data[key] = {**(data.get(key) or {}), **values}
    data["io"].update(timeout_s=0.5, watchdog_s=30.0)
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(data))
    sim = start_cell(path, services=("conveyor", "io", "servo"))
    cell = None
    try:
        config = load_cell_config(path)
        cell = build_cell(config, CellOptions(cycle=False, urls=sim.urls))
        cell.start()
        api = ApiController(cell)
        wait_for(lambda: cell.interlocks.stats.ticks > 2, 5, "the interlocks read the inputs", poll_s=0.01)
        api.command("reset")
        cell.machine.wait_for((State.IDLE,), 30)
        yield sim, cell, api
    finally:
        sim.plant.faults.clear()  # the devices answer again: a prompt close
        if cell is not None:
            cell.close()
        sim.close()


def attention_text(api: ApiController) -> str:
    return " | ".join(f["what"] for f in api.status()["attention"])


def test_can_frames_lost_during_the_quick_stop_escalate_and_are_retried_until_confirmed(rig):
    sim, cell, api = rig
    sim.plant.faults.inject("can_frame_loss", probability=1.0)
    t0 = time.monotonic()
    sim.plant.faults.inject("estop")
    text = wait_for(lambda: "stop not confirmed on" in attention_text(api) and attention_text(api), 10,
                    "status names the drives that did not confirm the stop", poll_s=0.01)
    shown_s = time.monotonic() - t0
    assert "Safe stop not confirmed (drives)" in text and "S1" in text, text
    # The next layer acted: the coupler's STO request is on, and the belt was stopped.
    assert cell.devices.io.read_outputs()["sto_request"] is True
    assert not cell.devices.conveyor.status().running
    # Still Aborting (not Aborted) while the drives do not confirm; the stop is retried.
    time.sleep(0.5)
    assert cell.machine.state is State.ABORTING
    assert "quick stop not confirmed" in api.status()["acting_error"]
    sim.plant.faults.clear("can_frame_loss")
    t1 = time.monotonic()
    cell.machine.wait_for((State.ABORTED,), 20)
    confirmed_s = time.monotonic() - t1
    wait_for(lambda: not cell.unconfirmed_stops(), 5, "every stop confirmed", poll_s=0.01)
    assert "not confirmed" not in attention_text(api)
    print(f"\nCAN frames lost: status said 'stop not confirmed on …' after {shown_s * 1000:.0f} ms; "
          f"Aborted {confirmed_s * 1000:.0f} ms after the bus came back")


def test_the_conveyor_refusing_the_stop_keeps_the_cell_aborting_until_it_takes_it(rig):
    sim, cell, api = rig
    sim.plant.faults.inject("modbus_exception", target="conveyor", code=4)
    t0 = time.monotonic()
    sim.plant.faults.inject("estop")
    wait_for(lambda: "Safe stop not confirmed (belt)" in attention_text(api), 10,
             "status says the belt stop is not confirmed", poll_s=0.01)
    shown_s = time.monotonic() - t0
    # The drives confirm theirs (at once, or at a retry on a loaded machine); the belt's stays unconfirmed.
    wait_for(lambda: "drives" not in cell.unconfirmed_stops(), 5, "the drives confirmed the quick stop", poll_s=0.01)
    assert "belt" in cell.unconfirmed_stops()
    time.sleep(0.5)
    assert cell.machine.state is State.ABORTING and "belt stop not confirmed" in cell.acting_error
    sim.plant.faults.clear("modbus_exception")
    t1 = time.monotonic()
    cell.machine.wait_for((State.ABORTED,), 20)
    confirmed_s = time.monotonic() - t1
    assert not cell.devices.conveyor.status().running
    print(f"\nconveyor refuses the stop: status said 'Safe stop not confirmed (belt)' after {shown_s * 1000:.0f} ms; "
          f"Aborted {confirmed_s * 1000:.0f} ms after the drive took it")


def test_a_silent_coupler_during_the_safe_stop_is_shown_and_the_stops_still_confirmed(rig):
    sim, cell, api = rig
    t0 = time.monotonic()
    sim.plant.faults.inject("modbus_drop", target="io")  # the inputs unreadable: fail safe, an open chain
    cell.machine.wait_for((State.ABORTED,), 20)
    aborted_s = time.monotonic() - t0
    assert "safety inputs unreadable" in cell.last_stop.reason
    text = attention_text(api)
    assert "The I/O coupler does not answer" in text, text
    # Drives and belt confirm theirs (a quick stop late on a loaded machine: at a retry).
    wait_for(lambda: not cell.unconfirmed_stops(), 5, "every stop confirmed", poll_s=0.01)
    print(f"\ncoupler silent: Aborted (stops confirmed) after {aborted_s * 1000:.0f} ms; "
          "status: 'The I/O coupler does not answer'")


def test_a_silent_coupler_and_lost_can_frames_show_both_unconfirmed_parts(rig):
    sim, cell, api = rig
    sim.plant.faults.inject("can_frame_loss", probability=1.0)
    t0 = time.monotonic()
    sim.plant.faults.inject("modbus_drop", target="io")
    wait_for(lambda: {"drives", "sto request"} <= set(cell.unconfirmed_stops()), 15,
             "the drives' stop and the STO request both unconfirmed", poll_s=0.01)
    shown_s = time.monotonic() - t0
    assert cell.machine.state is State.ABORTING
    text = attention_text(api)
    assert "(drives)" in text and "(sto request)" in text and "does not answer" in text, text
    sim.plant.faults.clear()
    t1 = time.monotonic()
    cell.machine.wait_for((State.ABORTED,), 20)
    print(f"\ncoupler silent and CAN frames lost: status showed drives + STO request unconfirmed after "
          f"{shown_s * 1000:.0f} ms; Aborted {(time.monotonic() - t1) * 1000:.0f} ms after both came back")
