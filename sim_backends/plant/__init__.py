"""The one plant model that every simulated device shares.

The plant owns the physical truth of the cell: the belt and the items on it,
the pneumatics (compressor pressure, suction pads and their vacuum), the
safety inputs (E-stop chain, door, buttons) and the arm's joints.  Each part is
a component with ``step(dt_s, plant)``; :class:`Plant` advances them all from
one thread under one lock, in plant time (:class:`~sim_backends.clock.SimClock`).

Simulated devices (Modbus servers, CANopen nodes, cameras) read and write the
plant only while holding ``plant.lock``.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Protocol

from sim_backends.clock import SimClock
from sim_backends.faults import Faults
from sim_backends.realtime import enter_hardware_thread


class Component(Protocol):
    def step(self, dt_s: float, plant: "Plant") -> None: ...


@dataclass
class SafetyInputs:
    """Inputs of the safety chain and the operator buttons (1 = healthy/closed/pressed)."""

    estop_healthy: bool = True
    door_closed: bool = True
    start_button: bool = False
    reset_button: bool = False

    def step(self, dt_s: float, plant: "Plant") -> None:  # static unless a test changes it
        return None


@dataclass
class SafetyCounters:
    """Counted by the plant itself, independent of the controller:
    targets that move while the E-stop chain is open, and commanded positions
    that leave the safe volume (``Arm`` counts each entry into the outside state)."""

    EVENTS_MAX = 1000  # a soak run with a broken controller must not grow the list for ever

    motion_while_estop_open: int = 0
    position_outside_safe_volume: int = 0
    events: list[str] = field(default_factory=list)

    def record(self, text: str) -> None:
        """Keep ``text`` (the first EVENTS_MAX events; the counters go on counting)."""
        if len(self.events) < self.EVENTS_MAX:
            self.events.append(text)


class Plant:
    """All components plus the clock; ``start()`` runs the stepping thread."""

    # 2 ms of plant time per integration step: fine enough for the fastest
    # dynamics modelled (vacuum builds in ~50 ms, the belt moves 0.5 mm at
    # 250 mm/s), coarse enough that Python keeps up at several times real time.
    STEP_PLANT_S = 0.002

    def __init__(self, clock: SimClock | None = None, *, hardware_priority: int = 0) -> None:
        self.clock = clock or SimClock()
        #: SCHED_FIFO priority of the plant's thread and the simulated drives' (sim_backends/realtime.py).
        self.hardware_priority = hardware_priority
        self.lock = threading.RLock()
        self.safety = SafetyInputs()
        self.safety_counters = SafetyCounters()
        self.faults = Faults(self.clock)
        self.components: dict[str, Component] = {"safety": self.safety}
        self._time_s = self.clock.now()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def add(self, name: str, component: Component) -> Component:
        """Register a component (belt, pneumatics, arm, ...) under ``name``."""
        with self.lock:
            self.components[name] = component
            setattr(self, name, component)
        return component

    @property
    def time_s(self) -> float:
        return self._time_s

    def advance_to(self, plant_time_s: float) -> None:
        """Integrate every component up to ``plant_time_s`` in fixed steps."""
        # The lock is taken per step, not for the whole catch-up: a simulated
        # device serving a request waits at most one step for it.
        while self._time_s + self.STEP_PLANT_S <= plant_time_s:
            with self.lock:
                for component in self.components.values():
                    component.step(self.STEP_PLANT_S, self)
                self._time_s += self.STEP_PLANT_S

    def remove_item(self, item_id: str) -> str:
        """The operator takes item ``item_id`` away (off the belt, out of the pads,
        off the floor); it stays listed with state ``removed_by_operator``.
        Returns the state it had; KeyError for an unknown id."""
        with self.lock:
            items = getattr(self, "items", None)
            if items is None:
                raise KeyError(item_id)
            item = items[item_id]
            pneumatics = getattr(self, "pneumatics", None)
            if pneumatics is not None and hasattr(pneumatics, "forget"):
                pneumatics.forget(item)  # the pads no longer seal: their vacuum decays
            return items.remove_by_operator(item_id)

    def start(self) -> None:
        if self._thread is not None:
            return
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="cellctl-sim-plant", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

    def _run(self) -> None:
        enter_hardware_thread(self.hardware_priority)
        while not self._stop.is_set():
            self.advance_to(self.clock.now())
            self._stop.wait(0.001)

    def __enter__(self) -> "Plant":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
