"""The fault plan of a soak: which fault, with which parameters, when.

Pure and seeded: the same profile, item count and seed give the same plan.
Moments are in *item progress* (0 … N: items finished plus the fraction of
the current item's nominal plant time, :attr:`Profile.item_plant_s`), drawn
as the points of a Poisson process conditioned on the profile's count
(uniform order statistics = exponential gaps), so the faults land at random
moments of random cycle steps whatever the run's real pace.

>>> from sim_backends.soak.profiles import get_profile
>>> plan = plan_faults(get_profile("ci"), seed=3)
>>> len(plan), plan == plan_faults(get_profile("ci"), seed=3)
(18, True)
>>> all(a.at_progress <= b.at_progress for a, b in zip(plan, plan[1:]))
True
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from sim_backends.soak.profiles import FAULT_KINDS, Profile

MODBUS_TARGETS = ("conveyor", "io")
CAMERAS = ("model", "left", "right")
DRIVE_NODES = tuple(range(1, 8))  # PA-10 joints S1..W2 = CANopen nodes 1..7
# CiA 402 error codes (0x603F): continuous over-current, motor over-temperature, following error.
DRIVE_FAULT_CODES = (0x2310, 0x4310, 0x8611)


@dataclass(frozen=True)
class PlannedFault:
    index: int
    kind: str
    at_progress: float
    duration_s: float  # plant seconds
    params: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def kind_sequence(profile: Profile, rng: np.random.Generator) -> list[str]:
    """``profile.faults`` kinds: every kind ``min_each`` times (as far as the count
    allows), the rest uniform over the catalogue, shuffled.

    >>> from sim_backends.soak.profiles import get_profile
    >>> kinds = kind_sequence(get_profile("full"), np.random.default_rng(0))
    >>> len(kinds), min(Counter(kinds).values()) >= 10
    (240, True)
    """
    kinds: list[str] = []
    for _ in range(profile.min_each):
        kinds += list(FAULT_KINDS)
    kinds = kinds[: profile.faults]
    extra = profile.faults - len(kinds)
    kinds += [FAULT_KINDS[i] for i in rng.integers(0, len(FAULT_KINDS), size=extra)]
    order = rng.permutation(len(kinds))
    return [kinds[i] for i in order]


def fault_params(kind: str, rng: np.random.Generator) -> dict[str, Any]:
    """The parameters of one fault of ``kind`` (see sim_backends.faults.KINDS)."""
    if kind.startswith("modbus_"):
        params: dict[str, Any] = {"target": MODBUS_TARGETS[int(rng.integers(len(MODBUS_TARGETS)))]}
        if kind == "modbus_delay":
            params["delay_s"] = round(float(rng.uniform(0.1, 0.6)), 3)  # real seconds, under the 1 s timeout mostly
        if kind == "modbus_exception":
            params["code"] = int(rng.choice([4, 6]))  # server device failure, server busy
        return params
    if kind == "can_frame_loss":
        return {"probability": round(float(rng.uniform(0.05, 0.3)), 3)}
    if kind == "drive_fault":
        return {"node": int(rng.choice(DRIVE_NODES)), "code": int(rng.choice(DRIVE_FAULT_CODES))}
    if kind == "heartbeat_lost":
        return {"node": int(rng.choice(DRIVE_NODES))}
    if kind in ("camera_black", "camera_frozen"):
        return {"target": CAMERAS[int(rng.integers(len(CAMERAS)))]}
    if kind == "vacuum_leak":
        choice = int(rng.integers(5))
        return {"pad": "all" if choice == 4 else choice + 1}
    return {}


def plan_faults(profile: Profile, seed: int) -> list[PlannedFault]:
    """The whole plan, ordered by moment."""
    rng = np.random.default_rng([seed, 7])
    kinds = kind_sequence(profile, rng)
    # Keep the first and last half item free: the cell starts, and the run ends, clean.
    span = max(profile.items - 1.0, 0.5)
    moments = np.sort(rng.uniform(0.5, 0.5 + span, size=len(kinds)))
    plan = []
    for index, (kind, moment) in enumerate(zip(kinds, moments)):
        low, high = profile.durations_s[kind]
        plan.append(PlannedFault(index=index, kind=kind, at_progress=round(float(moment), 4),
                                 duration_s=round(float(rng.uniform(low, high)), 3), params=fault_params(kind, rng)))
    return plan


def counts_by_kind(plan: list[PlannedFault]) -> dict[str, int]:
    counts = Counter(f.kind for f in plan)
    return {kind: counts.get(kind, 0) for kind in FAULT_KINDS}
