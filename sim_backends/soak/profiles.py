"""Soak profiles: how many items, how many faults of which kinds, how fast.

A profile is data (:data:`PROFILES`); :func:`get_profile` validates a name
with a one-line error that lists the allowed ones.

>>> get_profile("ci").name
'ci'
>>> get_profile("nightly")
Traceback (most recent call last):
...
cellctl.errors.ConfigError: --faults: unknown profile 'nightly'; allowed: ci, full, none
>>> sorted(set(FAULT_KINDS) - set(PLANT_KINDS))
['daemon_kill', 'hold', 'stop']
"""

from __future__ import annotations

from dataclasses import dataclass, field

from cellctl.errors import ConfigError
from sim_backends.faults import KINDS

#: Faults the plant injects itself (``POST /faults``), in catalogue order.
PLANT_KINDS: tuple[str, ...] = tuple(KINDS)
#: What the soak's operator does itself: Hold then Unhold, Stop then Reset/Start,
#: and SIGKILL of the daemon followed by its restart (the service manager's job).
OPERATOR_KINDS: tuple[str, ...] = ("hold", "stop", "daemon_kill")
FAULT_KINDS: tuple[str, ...] = PLANT_KINDS + OPERATOR_KINDS

#: Plant seconds each fault lasts (uniform in [low, high]); a drive fault latches
#: in the drive, its injection only has to outlast one servo period.
DEFAULT_DURATIONS_S: dict[str, tuple[float, float]] = {
    "modbus_drop": (0.3, 3.0),
    "modbus_delay": (1.0, 5.0),
    "modbus_exception": (0.3, 3.0),
    "modbus_disconnect": (0.5, 4.0),
    "modbus_garbage": (0.3, 2.0),
    "can_frame_loss": (1.0, 6.0),
    "can_bus_off": (0.2, 2.0),
    "drive_fault": (0.3, 0.6),
    "heartbeat_lost": (0.5, 4.0),
    "camera_black": (0.5, 4.0),
    "camera_frozen": (0.5, 4.0),
    "vacuum_leak": (3.0, 12.0),
    "air_pressure_drop": (0.5, 5.0),
    "estop": (1.0, 4.0),
    "door_open": (1.0, 4.0),
    "hold": (1.0, 5.0),
    "stop": (1.0, 3.0),
    "daemon_kill": (0.0, 0.0),
}


@dataclass(frozen=True)
class Profile:
    name: str
    items: int
    faults: int
    #: Every kind at least this often (when ``faults`` allows).
    min_each: int
    #: Plant clock K × real time (the daemon gets the same K).
    speed: float
    #: Every n-th item is swapped for another cloth after its model photo (0: none).
    wrong_every: int
    #: Plant seconds an item takes through the cell when nothing goes wrong
    #: (scales the random moments of the faults between items).
    item_plant_s: float
    durations_s: dict[str, tuple[float, float]] = field(default_factory=lambda: dict(DEFAULT_DURATIONS_S))
    description: str = ""

    def scaled(self, items: int) -> "Profile":
        """The same profile for ``items`` items: the fault count scales with them,
        never below one of every kind × ``min_each``."""
        if items == self.items:
            return self
        faults = max(round(self.faults * items / self.items), len(FAULT_KINDS) * self.min_each)
        return Profile(self.name, items, faults, self.min_each, self.speed, self.wrong_every, self.item_plant_s,
                       dict(self.durations_s), self.description)


PROFILES: dict[str, Profile] = {
    "ci": Profile("ci", items=10, faults=18, min_each=1, speed=4.0, wrong_every=10, item_plant_s=40.0,
                  description="make test: every kind once, a few minutes real"),
    "full": Profile("full", items=500, faults=240, min_each=10, speed=4.0, wrong_every=25, item_plant_s=40.0,
                    description="500 items, >= 200 faults, >= 10 of every kind"),
    "none": Profile("none", items=100, faults=0, min_each=0, speed=4.0, wrong_every=0, item_plant_s=40.0,
                    description="no injected fault: every intervention and following-error fault is the cell's own"),
}


def get_profile(name: str) -> Profile:
    try:
        return PROFILES[name]
    except KeyError:
        raise ConfigError(f"--faults: unknown profile {name!r}; allowed: {', '.join(PROFILES)}") from None
