"""The conveyor belt and its drive: ramped speed, encoder, faults, photo-eyes.

Register with ``plant.add("belt", Belt())``; items come from ``plant.items``
(:class:`~sim_backends.plant.items.Items`) when that component exists.  An
item on the belt moves with it: y = y_at_load + (s - s_at_load).

The drive follows its speed setpoint with the acceleration limit (below: a
0.2 s ramp covers 20 mm, then 0.8 s at 200 mm/s); it stops
(and latches fault 6, safe torque off) when the E-stop chain opens, and
latches any fault injected with ``plant.faults.inject("drive_fault",
target="conveyor", code=n)`` or :meth:`Belt.trip`.  A fault clears only on a
rising edge of the fault-reset bit when its cause is gone.

>>> from sim_backends.plant import Plant
>>> plant = Plant(); belt = plant.add("belt", Belt())
>>> belt.command(run=True, speed_setpoint_mm_s=200, acceleration_mm_s2=1000)
>>> plant.advance_to(1.0)
>>> round(belt.speed_mm_s, 6), abs(belt.position_mm - 180.0) < 0.5, belt.at_speed
(200.0, True, True)

Every rising edge of a photo-eye is counted in ``edge_counts`` (the drive's
counter inputs); with ``stop_at_eye`` armed the drive clears its run bit on
that eye's next rising edge, in the plant step that sees it:

>>> from types import SimpleNamespace
>>> from sim_backends.plant.items import Items
>>> p3 = Plant(); items = p3.add("items", Items()); b3 = p3.add("belt", Belt())
>>> b3.stop_at_eye = "model_station"
>>> b3.command(run=True, speed_setpoint_mm_s=200, acceleration_mm_s2=1000)
>>> _ = items.load(SimpleNamespace(size_mm=(200.0, 100.0), thickness_mm=10.0), y_mm=-1200.0)
>>> p3.advance_to(3.0)   # one catch-up; the host never polled
>>> b3.edge_counts["model_station"], b3.run, b3.stop_at_eye, round(b3.speed_mm_s, 3)
(1, False, None, 0.0)
>>> abs(items.on_belt()[0].y_mm + items.on_belt()[0].footprint_half_extent_y_mm() - (-900.0)) < 25  # stopped at the beam
True

Communication-loss watchdog (holding register comm_timeout of the drive):
with ``comm_timeout_s`` > 0, when no answered request has restarted it
(:meth:`Belt.communication`) for ``comm_timeout_s`` of *plant* time while the
run bit is set, the drive ramps the belt down with its normal deceleration and
latches fault 0x7520 (communication loss); a fault reset clears it.

>>> p2 = Plant(); b2 = p2.add("belt", Belt())
>>> b2.command(comm_timeout_s=0.5, now_s=p2.time_s)
>>> b2.command(run=True, speed_setpoint_mm_s=100, now_s=p2.time_s)
>>> p2.advance_to(0.4); b2.running, b2.fault_code
(True, 0)
>>> p2.advance_to(0.6); b2.run, hex(b2.fault_code), b2.speed_mm_s > 0   # ramping down
(False, '0x7520', True)
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sim_backends.plant.items import BELT_END_Y_MM, BELT_START_Y_MM

FAULT_SAFE_TORQUE_OFF = 6
FAULT_COMMUNICATION_LOSS = 0x7520  # = drivers.conveyor.codec.FAULT_COMMUNICATION_LOSS

DEFAULT_PHOTO_EYES_Y_MM = {"entry": -1400.0, "model_station": -900.0, "pick_station": 0.0, "belt_end": 500.0}


@dataclass
class Belt:
    photo_eyes_y_mm: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_PHOTO_EYES_Y_MM))
    max_speed_mm_s: float = 500.0
    at_speed_tolerance_mm_s: float = 2.0
    # commanded by the drive's registers
    run: bool = False
    reverse: bool = False
    speed_setpoint_mm_s: float = 0.0
    acceleration_mm_s2: float = 1000.0
    remote_enabled: bool = True
    comm_timeout_s: float = 0.0  # communication-loss watchdog, plant seconds; 0 = off (factory default)
    # state
    last_communication_s: float = 0.0  # plant time of the last answered request
    comm_loss_trips: int = 0
    speed_mm_s: float = 0.0  # signed
    position_mm: float = 0.0  # encoder, signed; the register wraps it
    fault_code: int = 0
    eyes: dict[str, bool] = field(default_factory=dict)
    edge_counts: dict[str, int] = field(default_factory=dict)  # rising edges per eye, uint16 (the drive's counters)
    stop_at_eye: str | None = None  # armed: the drive clears run on this eye's next rising edge
    stops_at_eye: int = 0
    _last_fault_reset: bool = False
    _reset_requested: bool = False

    def __post_init__(self) -> None:
        self.eyes = {name: False for name in self.photo_eyes_y_mm}
        self.edge_counts = {name: 0 for name in self.photo_eyes_y_mm}

    # -- commands (from the Modbus server, under plant.lock) ----------------
    def command(self, *, run: bool | None = None, reverse: bool | None = None, fault_reset: bool | None = None,
                speed_setpoint_mm_s: float | None = None, acceleration_mm_s2: float | None = None,
                comm_timeout_s: float | None = None, now_s: float | None = None) -> None:
        # Setting the watchdog or the run bit (re)arms it from now: the request
        # doing so is being answered (its answer calls communication() as well).
        if now_s is not None and (comm_timeout_s is not None or (run and not self.run)):
            self.communication(now_s)
        if comm_timeout_s is not None:
            self.comm_timeout_s = max(0.0, float(comm_timeout_s))
        if run is not None:
            self.run = bool(run)
        if reverse is not None:
            self.reverse = bool(reverse)
        if speed_setpoint_mm_s is not None:
            self.speed_setpoint_mm_s = min(max(0.0, float(speed_setpoint_mm_s)), self.max_speed_mm_s)
        if acceleration_mm_s2 is not None:
            self.acceleration_mm_s2 = max(1.0, float(acceleration_mm_s2))
        if fault_reset is not None:
            if fault_reset and not self._last_fault_reset:
                self._reset_requested = True  # acted on by step() if the cause is gone
            self._last_fault_reset = bool(fault_reset)

    def communication(self, now_s: float) -> None:
        """An answered request at plant time ``now_s``: restarts the communication watchdog."""
        self.last_communication_s = max(self.last_communication_s, float(now_s))

    def trip(self, code: int) -> None:
        """Latch drive fault ``code`` (test helper; the drive coasts to a stop)."""
        self.fault_code = int(code)

    # -- read by the server ---------------------------------------------------
    @property
    def fault(self) -> bool:
        return self.fault_code != 0

    @property
    def running(self) -> bool:
        return self.run and not self.fault

    @property
    def at_speed(self) -> bool:
        target = self._target_speed()
        return self.running and target != 0 and abs(self.speed_mm_s - target) <= self.at_speed_tolerance_mm_s

    def _target_speed(self) -> float:
        if not (self.run and not self.fault and self.remote_enabled):
            return 0.0
        return -self.speed_setpoint_mm_s if self.reverse else self.speed_setpoint_mm_s

    # -- physics --------------------------------------------------------------
    def step(self, dt_s: float, plant) -> None:
        faults = getattr(plant, "faults", None)
        injected = None if faults is None else faults.active("drive_fault", target="conveyor", node="conveyor")
        safety = getattr(plant, "safety", None)
        estop_open = (safety is not None and not safety.estop_healthy) or (
            faults is not None and faults.active("estop") is not None
        )
        if self._reset_requested:
            self._reset_requested = False
            if injected is None and not estop_open:
                self.fault_code = 0
        if (not self.fault and self.run and self.comm_timeout_s > 0
                and plant.time_s - self.last_communication_s > self.comm_timeout_s):
            self.fault_code = FAULT_COMMUNICATION_LOSS
            self.comm_loss_trips += 1
        if not self.fault:
            if estop_open:
                self.fault_code = FAULT_SAFE_TORQUE_OFF
            elif injected is not None:
                self.fault_code = int(injected.get("code", 1))
        if self.fault_code == FAULT_COMMUNICATION_LOSS:
            decel = self.acceleration_mm_s2  # comm-loss action "ramp stop", as on a VFD
            self.run = False
        elif self.fault:
            # Coast: torque is off; a belt with load stops within a few cm.
            decel = 4 * self.acceleration_mm_s2
            self.run = False
        else:
            decel = self.acceleration_mm_s2
        target = self._target_speed()
        step = (self.acceleration_mm_s2 if abs(target) > abs(self.speed_mm_s) else decel) * dt_s
        if abs(target - self.speed_mm_s) <= step:
            self.speed_mm_s = target
        else:
            self.speed_mm_s += step if target > self.speed_mm_s else -step
        travel = self.speed_mm_s * dt_s
        self.position_mm += travel
        items = getattr(plant, "items", None)
        if items is None:
            self.eyes = {name: False for name in self.photo_eyes_y_mm}
            return
        for item in items.on_belt():
            item.y_mm += travel
            if item.y_mm > BELT_END_Y_MM + item.footprint_half_extent_y_mm():
                items.place_dropped(item, item.x_mm, REJECT_DROP_Y_MM)  # falls off the end into the reject bin
            elif item.y_mm < BELT_START_Y_MM - item.footprint_half_extent_y_mm():
                item.set_state("fallen")
        eyes = {name: self._blocked(y, items) for name, y in self.photo_eyes_y_mm.items()}
        for name, blocked in eyes.items():
            if blocked and not self.eyes.get(name, False):
                # Counted in the plant step, so a host that polls late still sees the edge.
                self.edge_counts[name] = (self.edge_counts.get(name, 0) + 1) & 0xFFFF
                if self.stop_at_eye == name:
                    self.run = False  # ramps down with the acceleration, as a stop command
                    self.stop_at_eye = None
                    self.stops_at_eye += 1
        self.eyes = eyes

    @staticmethod
    def _blocked(beam_y_mm: float, items) -> bool:
        for item in items.on_belt():
            if abs(item.y_mm - beam_y_mm) <= item.footprint_half_extent_y_mm():
                return True
        return False


REJECT_DROP_Y_MM = 800.0  # the reject bin past the belt end (world geometry)
