"""A plant, the simulated drives and a connected link, per backend.

Backends: the CANopen link on python-can's virtual bus and on SLCAN over a
pty (both in this process), and the servo streamer process
(``backend: streamer``, spawned by the link) on SLCAN over a pty.  The
contract suite also runs on the virtual bus with every joint in interpolated
position mode (``virtual-ip``); the slower runs stay CSP.
"""

from __future__ import annotations

import shutil
import tempfile
import time
import uuid
from dataclasses import dataclass

import pytest

from drivers.servo import cia402
from drivers.servo.canopen_link import CanopenServoLink
from drivers.servo.config import ServoConfig
from drivers.servo.streamer.client import StreamerServoLink
from sim_backends.canopen import SimService, start_servo_nodes
from sim_backends.plant import Plant
from sim_backends.plant.arm import Arm

# Short heartbeats keep the loss tests fast; the slcan run uses a longer
# period because python-can's slcan reader takes the bytes one at a time.
TEST_TIMING = dict(master_heartbeat_s=0.05, drive_heartbeat_s=0.05, heartbeat_timeout_s=0.5,
                   reconnect_interval_s=0.1, connect_timeout_s=8.0, sdo_timeout_s=2.0)
PERIOD_S = {"virtual": 0.004, "slcan": 0.01, "streamer": 0.01}


@dataclass
class Rig:
    plant: Plant
    service: SimService
    link: CanopenServoLink | StreamerServoLink
    transport: str
    folder: str | None = None  # the streamer's socket folder

    def mode(self, name: str) -> int:
        """The joint's configured streaming mode (0x6060): CSP or IP."""
        return cia402.operation_mode(self.link.config.joints[self.link.joint_names.index(name)].operation_mode)

    @property
    def period_s(self) -> float:
        return self.link.config.period_s

    def drive(self, name: str):
        return self.service.drives.drives[self.link.joint_names.index(name)]

    def wait_for(self, predicate, timeout_s: float = 5.0, what: str = "condition"):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            value = predicate()
            if value:
                return value
            time.sleep(0.005)
        raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def ramp_source(start, velocity, until_s: float, seen: list | None = None):
    """A stream source: ``start + velocity * t_s`` until ``t_s >= until_s``
    (then StopIteration); each call's (cycle_index, t_s) appended to ``seen``."""

    def source(cycle_index, t_s):
        if seen is not None:
            seen.append((cycle_index, t_s))
        if t_s >= until_s:
            raise StopIteration
        return start + velocity * t_s

    return source


def joints_in_modes(modes) -> list[dict]:
    """The default joints, S1..W2 in ``modes`` ("csp"/"ip" each, or one for all)."""
    modes = [modes] * 7 if isinstance(modes, str) else list(modes)
    return [{**joint.model_dump(), "operation_mode": mode} for joint, mode in zip(ServoConfig().joints, modes)]


def make_rig(transport: str, arm: Arm | None = None, *, operation_modes="csp", **overrides) -> Rig:
    if operation_modes != "csp":
        overrides.setdefault("joints", joints_in_modes(operation_modes))
    config = ServoConfig(channel=f"test-servo-{uuid.uuid4().hex[:8]}", period_s=PERIOD_S[transport],
                         **{**TEST_TIMING, **overrides})
    plant = Plant()
    if arm is not None:
        plant.add("arm", arm)
    plant.start()
    service = start_servo_nodes(plant, config, transport="slcan" if transport == "streamer" else transport)
    settings = config.model_dump(exclude={"interface", "channel"})
    if transport != "streamer":
        return Rig(plant, service, CanopenServoLink(ServoConfig.from_url(service.url, **settings)), transport)
    folder = tempfile.mkdtemp(prefix="cellctl-streamer-")
    settings.update(backend="streamer", streamer={"socket": f"{folder}/servo.sock", "spawn": True,
                                                  "lock_memory": False})
    return Rig(plant, service, StreamerServoLink(ServoConfig.from_url(service.url, **settings)), transport, folder)


def close_rig(rig: Rig) -> None:
    rig.link.close()
    rig.service.close()
    rig.plant.stop()
    if rig.folder is not None:
        shutil.rmtree(rig.folder, ignore_errors=True)


@pytest.fixture(params=["virtual", "virtual-ip", "slcan", "streamer"])
def rig(request):
    """Connected link over each transport (the contract suite's parameter);
    ``virtual-ip``: the virtual bus with every joint in IP mode."""
    marker = request.node.get_closest_marker("arm")
    arm = Arm(**marker.kwargs) if marker else None
    transport, _, mode = request.param.partition("-")
    rig = make_rig(transport, arm, operation_modes=mode or "csp")
    try:
        rig.link.connect()
        yield rig
    finally:
        close_rig(rig)


@pytest.fixture
def virtual_rig():
    rig = make_rig("virtual")
    try:
        rig.link.connect()
        yield rig
    finally:
        close_rig(rig)


@pytest.fixture
def slcan_rig():
    rig = make_rig("slcan")
    try:
        rig.link.connect()
        yield rig
    finally:
        close_rig(rig)


def pytest_configure(config):
    config.addinivalue_line("markers", "arm(**kwargs): Arm() arguments for the rig fixture")
