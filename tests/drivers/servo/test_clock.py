"""A plant clock K times faster than real time: the stream's t_s is plant time."""

from __future__ import annotations

import time
import uuid

import numpy as np
import pytest

from drivers.errors import DeviceFaultError
from drivers.servo.canopen_link import CanopenServoLink
from drivers.servo.config import ServoConfig
from sim_backends.canopen import start_servo_nodes
from sim_backends.clock import SimClock
from sim_backends.plant import Plant

from .conftest import TEST_TIMING


@pytest.fixture
def fast_rig():
    # K× plant time turns real scheduling gaps into K× longer plant gaps between
    # SYNCs (targets go stale for longer), hence a wider following error window.
    config = ServoConfig(channel=f"fast-{uuid.uuid4().hex[:8]}", period_s=0.004, following_error_window_rad=0.2,
                         **TEST_TIMING)
    plant = Plant(SimClock(speed=4.0))
    plant.start()
    service = start_servo_nodes(plant, config)
    link = CanopenServoLink(config, clock=plant.clock)
    try:
        link.connect()
        yield plant, service, link
    finally:
        link.close()
        service.close()
        plant.stop()


def test_with_k_4_each_cycle_spans_two_periods_of_plant_time_and_motion_keeps_plant_speed(fast_rig):
    plant, _, link = fast_rig
    # 4 ms / K = 1 ms would be below min_real_period_s (2 ms): one cycle = 8 ms of plant time.
    assert link._real_period_s() == pytest.approx(0.002)
    link.enable(timeout_s=5.0)
    start = link.positions_rad()
    amplitude = np.array([0.1, 0, 0, 0, 0, 0, 0])
    profile = lambda t: amplitude * (1 - np.cos(np.pi * min(t, 0.8) / 0.8))  # from rest to rest, 0.2 rad
    times = []

    def source(cycle_index, t_s):
        # Stop one cycle after t = 0.9 s, so the profile's end is sent even when
        # a loaded machine makes one cycle span more than 0.1 s of plant time.
        if times and times[-1] >= 0.9:
            raise StopIteration
        times.append(t_s)
        return start + profile(t_s)

    link.start_stream(source)
    assert link.wait_stream(timeout_s=5.0)
    assert link.stream_error is None  # the speed check used plant time: no false "too fast"
    steps = np.diff(times)
    # The floor holds: cycles span at least 8 ms of plant time, not 4 (load only lengthens them).
    assert float(np.median(steps)) > 0.006
    assert link.setpoints_rad()[0] - start[0] == pytest.approx(0.2, abs=1e-5)  # one count is 4.8e-6 rad
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        with plant.lock:
            moved = plant.arm.position_rad[0] - start[0]
        if abs(moved - 0.2) < 1e-3:
            break
        time.sleep(0.01)
    assert moved == pytest.approx(0.2, abs=1e-3)
    # 0.9 plant seconds of stream took about 0.9 / 4 real seconds
    assert len(times) < 0.9 / 0.008 * 1.5


def test_an_unknown_homing_method_is_a_homing_error(fast_rig):
    _, _, link = fast_rig
    link.enable(timeout_s=5.0)
    with pytest.raises(DeviceFaultError, match=r"joint S3: homing error \(statusword bit 13\)"):
        link.home("S3", method=99, timeout_s=2.0)
    deadline = time.monotonic() + 1.0
    while link.states()["S3"].mode != 8 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert link.states()["S3"].mode == 8 and not link.states()["S3"].homed


def test_clock_speed_in_the_config_scales_the_link_clock_without_a_clock_object():
    link = CanopenServoLink(ServoConfig(clock_speed=4.0, period_s=0.004))
    assert link._real_period_s() == pytest.approx(0.002)
    t0 = link.clock.now()
    time.sleep(0.05)
    assert 0.15 < link.clock.now() - t0 < 0.4
