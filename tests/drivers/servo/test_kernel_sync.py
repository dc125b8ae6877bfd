"""``kernel_sync``: SYNC from the bus's periodic task, the cycle thread sends only RPDOs.

On socketcan that task is the kernel's broadcast manager; there is no vcan
here, so the link runs over python-can's virtual bus, whose ``send_periodic``
is python-can's thread-based task: this covers the link's side (the periodic
SYNC started after configuration, none from the cycle thread, stopped at
close), not the kernel's timing.
"""

from __future__ import annotations

import time
import uuid

import can
import numpy as np
import pytest

from cellctl.config.loader import model_from_data
from cellctl.errors import ConfigError
from drivers.servo import cia402 as c
from drivers.servo.canopen_link import CanopenServoLink
from drivers.servo.config import ServoConfig
from sim_backends.canopen import start_servo_nodes
from sim_backends.plant import Plant

from .conftest import TEST_TIMING, ramp_source


class _VirtualBusLink(CanopenServoLink):
    """The socketcan configuration, on python-can's virtual bus of the simulated drives."""

    def __init__(self, config, channel: str) -> None:
        super().__init__(config)
        self._channel = channel
        self.sent_syncs = 0

    def _make_bus(self):
        return can.Bus(interface="virtual", channel=self._channel, receive_own_messages=False)

    def _send(self, cob_id, data):
        if cob_id == c.COB_SYNC:
            self.sent_syncs += 1
        super()._send(cob_id, data)


def test_kernel_sync_needs_socketcan():
    with pytest.raises(ConfigError, match="kernel_sync needs interface socketcan"):
        model_from_data({"kernel_sync": True, "interface": "slcan"}, ServoConfig, source="servo.yaml")
    assert not ServoConfig().kernel_sync


def test_with_kernel_sync_the_drives_follow_a_stream_on_the_periodic_sync_alone():
    channel = f"ksync-{uuid.uuid4().hex[:8]}"
    plant = Plant()
    plant.start()
    service = start_servo_nodes(plant, ServoConfig(channel=channel, **TEST_TIMING), transport="virtual")
    link = _VirtualBusLink(ServoConfig.from_url("socketcan://can-test", kernel_sync=True, **TEST_TIMING), channel)
    try:
        link.connect()
        link.enable(timeout_s=5.0)
        start = link.positions_rad()
        syncs_before = service.drives.syncs
        link.start_stream(ramp_source(start, np.array([0.2, 0, 0, 0, 0, 0, 0]), 0.3))
        assert link.wait_stream(timeout_s=5.0) and link.stream_error is None
        assert link.sent_syncs == 0  # every SYNC came from the periodic task
        assert service.drives.syncs - syncs_before > 0.3 / link.config.period_s * 0.3
        target = link.setpoints_rad()[0]
        deadline = time.monotonic() + 2.0
        while abs(link.positions_rad()[0] - target) > 1e-4 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert abs(link.positions_rad()[0] - target) < 1e-4
        link.close()
        # The periodic SYNC ends with the link: the drives' count stops growing
        # (once they have read what a loaded machine left queued on the bus).
        deadline, counts = time.monotonic() + 5.0, [service.drives.syncs]
        while time.monotonic() < deadline and (len(counts) < 2 or counts[-1] != counts[-2]):
            time.sleep(0.1)
            counts.append(service.drives.syncs)
        assert counts[-1] == counts[-2], counts
    finally:
        link.close()
        service.close()
        plant.stop()
