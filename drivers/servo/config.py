"""Configuration of the PA-10 servo link (the ``servo:`` section of the cell config).

>>> config = ServoConfig()
>>> [joint.name for joint in config.joints]
['S1', 'S2', 'S3', 'E1', 'E2', 'W1', 'W2']
>>> config.period_s, config.interface
(0.004, 'virtual')
>>> ServoConfig.from_url("slcan:///dev/ttyACM0").channel
'/dev/ttyACM0'
>>> from drivers.validation import validate_config
>>> validate_config({"period_s": 0}, ServoConfig, source="servo.yaml")
Traceback (most recent call last):
...
drivers.errors.DriverConfigError: servo.yaml: period_s: Input should be greater than 0 (got 0)
>>> joints = [{**joint, "operation_mode": "ip"} for joint in _DEFAULT_JOINTS]
>>> sorted({joint.operation_mode for joint in ServoConfig(joints=joints).joints})
['ip']
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from drivers.errors import DriverConfigError
from drivers.servo.cia402 import JointScale

JOINT_NAMES = ("S1", "S2", "S3", "E1", "E2", "W1", "W2")


class DriveJointConfig(BaseModel):
    """One PA-10 joint drive: CANopen node, encoder units, limits (radians)."""

    model_config = ConfigDict(extra="forbid")

    name: str
    node: int = Field(ge=1, le=127)
    counts_per_rev: int = Field(8192, gt=0)  # motor encoder counts per motor revolution
    gear_ratio: float = Field(100.0, gt=0)  # motor revolutions per joint revolution
    min_rad: float
    max_rad: float
    max_velocity_rad_s: float = Field(gt=0)
    # The streamer's jerk-limited stop (drivers.servo.streamer.stopping) stays within these.
    max_acceleration_rad_s2: float = Field(4.0, gt=0)
    max_jerk_rad_s3: float = Field(40.0, gt=0)
    # How the drive takes the stream's set-points: "csp" cyclic synchronous
    # position (0x6060 = 8, target 0x607A), or "ip" interpolated position
    # (0x6060 = 7, data record 0x60C1:01, linear interpolation 0x60C0 = 0
    # over the interpolation period 0x60C2) where the drive has that mode.
    operation_mode: Literal["csp", "ip"] = "csp"

    @model_validator(mode="after")
    def _range(self) -> "DriveJointConfig":
        if not self.min_rad < self.max_rad:
            raise ValueError(f"joint {self.name}: min_rad must be below max_rad")
        return self

    @property
    def scale(self) -> JointScale:
        return JointScale(self.counts_per_rev, self.gear_ratio)


def _deg(value: float) -> float:
    return math.radians(value)


# PA-10-7C joint ranges and speeds: the drivers' built-in defaults, which must
# equal the cell's arm file (config/arm.yaml, the one place for them; a test
# checks it and the cell config derives or checks the servo section against
# it at load); gear ratios of its harmonic drives rounded.  Node-ids 1-7
# in the order S1 ... W2.
_LIMIT_DEG = (177.0, 94.0, 174.0, 137.0, 255.0, 165.0, 255.0)
_SPEED_RAD_S = (1.0, 1.0, 1.0, 2.0, 2.0, 2 * math.pi, 2 * math.pi)
_GEAR_RATIO = (160.0, 160.0, 100.0, 100.0, 80.0, 80.0, 80.0)
_DEFAULT_JOINTS = [
    dict(name=JOINT_NAMES[i], node=i + 1, gear_ratio=_GEAR_RATIO[i], min_rad=_deg(-_LIMIT_DEG[i]),
         max_rad=_deg(_LIMIT_DEG[i]), max_velocity_rad_s=_SPEED_RAD_S[i])
    for i in range(7)
]


class StreamerConfig(BaseModel):
    """The servo streamer process (:mod:`drivers.servo.streamer`), used with ``backend: streamer``.

    The owner (the daemon) and the streamer read this same section: the
    streamer opens the bus with ``bus_backend`` and the rest of the servo
    section; the owner finds it at ``socket``.
    """

    model_config = ConfigDict(extra="forbid")

    socket: str = "/run/cellctl-streamer/servo.sock"
    bus_backend: Literal["canopen"] = "canopen"
    # The owner starts the streamer itself when none answers at `socket`, and
    # ends it at close (simulation, tests).  On a cell PC the streamer is its
    # own systemd unit (systemd/cellctl-streamer.service) and this stays off.
    spawn: bool = False
    # Real seconds of setpoints the owner keeps written ahead of the stream:
    # the longest stall of the owner that the motion rides through.
    lookahead_s: float = Field(0.5, gt=0, le=5.0)
    # The owner's interactive streams (jogging): a short look-ahead, so that a
    # released deadman reaches the arm quickly; a stall stops the jog.
    interactive_lookahead_s: float = Field(0.06, gt=0, le=1.0)
    ring_seconds: float = Field(8.0, gt=0, le=60.0)  # ring capacity, in plant seconds of samples
    orphan_hold_s: float = Field(30.0, gt=0)  # without an owner this long: drives disabled (brakes)
    realtime_priority: int = Field(0, ge=0, le=99)  # SCHED_FIFO priority; 0: the default scheduler
    lock_memory: bool = True  # mlockall(), where RLIMIT_MEMLOCK allows it
    attach_timeout_s: float = Field(20.0, gt=0)  # the owner waits this long for the streamer's socket


class ServoConfig(BaseModel):
    """Bus, timing and joints of the servo link.  Times in seconds."""

    model_config = ConfigDict(extra="forbid")

    backend: Literal["canopen", "sim", "streamer"] = "canopen"
    interface: Literal["virtual", "slcan", "socketcan"] = "virtual"
    channel: str = "cellctl-servo"
    bitrate: int = 1_000_000
    # slcan only: the serial line and the adapter's start-up time after open.
    tty_baudrate: int = 115200
    slcan_sleep_after_open_s: float = Field(0.0, ge=0)
    period_s: float = Field(0.004, gt=0, le=0.1)  # SYNC / CSP cycle, in the clock's seconds
    min_real_period_s: float = Field(0.002, gt=0)  # the cycle thread never runs faster than this
    # Seconds of the link's clock per real second when no clock object is
    # given: set it to K when the controller runs against `sim serve --speed K`
    # in another process (it cannot read the plant clock there).
    clock_speed: float = Field(1.0, gt=0)
    master_node_id: int = Field(0x7F, ge=1, le=127)
    master_heartbeat_s: float = Field(0.1, gt=0)  # 0x1017 of the master
    drive_heartbeat_s: float = Field(0.1, gt=0)  # written to each drive's 0x1017
    heartbeat_timeout_s: float = Field(0.4, gt=0)  # consumer time, both directions (0x1016)
    tpdo2_every_n_sync: int = Field(1, ge=1, le=240)  # transmission type of TPDO2 (velocity, error, brake)
    sdo_timeout_s: float = Field(0.3, gt=0)
    connect_timeout_s: float = Field(3.0, gt=0)
    reconnect_interval_s: float = Field(0.5, gt=0)
    quick_stop_option_code: int = Field(2, ge=0, le=8)  # 0x605A: 2 = quick stop ramp, then switch on disabled
    # Real seconds within which every drive's statusword must confirm a quick stop (quick_stop()).
    quick_stop_confirm_s: float = Field(0.25, gt=0, le=5)
    following_error_window_rad: float = Field(0.05, gt=0)  # 0x6065
    # socketcan only, off by default: SYNC from the kernel's broadcast manager
    # (python-can's send_periodic on a socketcan bus) every period, so a stalled
    # process delays no SYNC; the cycle thread then sends only the RPDOs, not
    # locked in phase with that SYNC (a set-point may take effect one SYNC
    # later).  Not covered by the simulated cell (no vcan there).
    kernel_sync: bool = False
    joints: list[DriveJointConfig] = Field(default_factory=lambda: [DriveJointConfig(**j) for j in _DEFAULT_JOINTS])
    streamer: StreamerConfig = Field(default_factory=StreamerConfig)

    @model_validator(mode="after")
    def _check(self) -> "ServoConfig":
        names = [joint.name for joint in self.joints]
        if len(self.joints) != 7:
            raise ValueError(f"joints: the PA-10 has 7 joints, got {len(self.joints)}")
        if len(set(names)) != 7:
            raise ValueError(f"joints: names must be unique, got {names}")
        nodes = [joint.node for joint in self.joints]
        if len(set(nodes)) != 7 or self.master_node_id in nodes:
            raise ValueError(f"joints: node-ids must be unique and differ from master_node_id, got {nodes}")
        if self.heartbeat_timeout_s <= max(self.master_heartbeat_s, self.drive_heartbeat_s):
            raise ValueError("heartbeat_timeout_s must exceed both heartbeat periods")
        if self.kernel_sync and self.interface != "socketcan":
            raise ValueError(f"kernel_sync needs interface socketcan (the kernel's broadcast manager), "
                             f"not {self.interface}")
        return self

    @classmethod
    def from_url(cls, url: str, **overrides) -> "ServoConfig":
        """``virtual://name``, ``slcan:///dev/ttyACM0`` or ``socketcan://can0``."""
        interface, sep, channel = url.partition("://")
        if not sep or interface not in ("virtual", "slcan", "socketcan") or not channel:
            raise DriverConfigError(f"servo url {url!r}: expected virtual://NAME, slcan:///dev/PORT or socketcan://IFACE")
        return cls(interface=interface, channel=channel, **overrides)

    def url(self) -> str:
        return f"{self.interface}://{self.channel}"
