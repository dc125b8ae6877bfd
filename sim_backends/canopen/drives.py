"""Seven simulated CiA 402 joint drives served by ONE responder (no threads here).

Why hand-written and not ``canopen.LocalNode``: a LocalNode cannot send its
TPDOs on SYNC (only on a timer or on request), runs one SDO server and one
set of callbacks per node through the Network's notifier, and allocates a
Message and a decoded value per frame.  At 7 nodes × 250 Hz that is several
thousand frames/s on 2 cores; this responder handles a frame with one dict
lookup and reuses its TPDO buffers.

The transport (``sim_backends.canopen.ports``) calls :meth:`DriveSet.handle`
for each received frame and :meth:`DriveSet.tick` every millisecond or so;
frames go out through the ``send(cob_id, data)`` callback.

Modes: CSP (0x6060 = 8: the target 0x607A of the last RPDO1 takes effect at
SYNC), interpolated position (7: the same at SYNC for the data record
0x60C1:01, while controlword bit 4 "enable ip mode" is set; statusword bit
12 "ip mode active"; linear interpolation 0x60C0 = 0 only, any other
sub-mode is refused with an SDO abort; one record, no input buffer) and
homing (6).  In both position modes the demand goes linearly from the
previous set-point to the new one over the interpolation period 0x60C2
(:meth:`sim_backends.plant.arm.Arm.set_target`), and the plant checks the
following error (0x6065) against that demand the same way.

Time: communication timing (heartbeat producer/consumer) is REAL time, like
the master's; motion (CSP targets per SYNC, the arm's dynamics) is PLANT
time.  So a plant clock running K× faster keeps heartbeats valid while one
SYNC spans ``K × real period`` plant seconds: the drive measures the plant
time between SYNCs for its velocity feed-forward.
"""

from __future__ import annotations

import collections
import random
import struct
import time
from typing import Callable

from drivers.servo import cia402 as c
from drivers.servo.cia402 import PowerState
from drivers.servo.config import ServoConfig
from drivers.servo.dictionary import OBJECTS
from sim_backends.plant import arm as arm_module

# SDO abort codes (CiA 301 table 22)
ABORT_COMMAND = 0x05040001
ABORT_READ_ONLY = 0x06010002
ABORT_NO_OBJECT = 0x06020000
ABORT_LENGTH = 0x06070010
ABORT_MAPPING = 0x06040042
ABORT_RANGE = 0x06090030
ABORT_STATE = 0x08000022  # data cannot be transferred because of the device state

DEFAULT_DRIVE_FAULT_CODE = 0x2310  # continuous over-current (CiA 402 error code)
_NMT_BYTE = {"pre": c.HEARTBEAT_PRE_OPERATIONAL, "op": c.HEARTBEAT_OPERATIONAL, "stopped": c.HEARTBEAT_STOPPED}
_MODES = (c.MODE_CSP, c.MODE_IP, c.MODE_HOMING)  # modes of operation (0x6060) the drives implement
_IP_RECORD_ENTRY = c.mapping_entry(c.INTERPOLATION_DATA_RECORD, 1, 32)
_FORMATS = {"u8": "<B", "i8": "<b", "u16": "<H", "i16": "<h", "u32": "<I", "i32": "<i"}


class SimDrive:
    """State of one node."""

    def __init__(self, joint: int, node: int, counts_per_rad: float) -> None:
        self.joint = joint
        self.node = node
        self.counts_per_rad = counts_per_rad
        self.tpdo1 = bytearray(c.TPDO1_SIZE)
        self.tpdo2 = bytearray(c.TPDO2_SIZE)
        self.reset_communication()
        self.power_state = PowerState.SWITCH_ON_DISABLED
        self.error_code = 0
        self.last_controlword = 0
        self.rpdo_target_counts = 0
        self.mode = c.MODE_CSP
        self.ip_active = False  # IP mode: enabled, mode 7 and controlword bit 4 set
        self.ip_record_counts = 0  # 0x60C1:01, the interpolation data record
        self.homing_active = False
        self.homing_attained = False
        self.homing_error = False
        self.master_seen_s: float | None = None
        self.master_lost = False
        # (SYNCs seen so far, new state, monotonic s) per transition, for latency checks.
        self.transitions: collections.deque = collections.deque(maxlen=64)

    def interpolation_period_s(self) -> float:
        """0x60C2: the cycle the master promises, value × 10^index seconds."""
        values = self.values
        return values[(c.INTERPOLATION_TIME_PERIOD, 1)] * 10.0 ** values[(c.INTERPOLATION_TIME_PERIOD, 2)]

    def reset_communication(self) -> None:
        self.values = {key: entry.default for key, entry in OBJECTS.items()}
        self.nmt = "pre"
        self.next_heartbeat_s = 0.0
        self.sync_count = 0

    def pdo_enabled(self, communication: int) -> bool:
        return not self.values[(communication, 1)] & 0x80000000


class DriveSet:
    """The seven drives on one bus, sharing the plant's arm."""

    def __init__(self, plant, config: ServoConfig, send: Callable[[int, bytes], None]) -> None:
        self.plant = plant
        self.config = config
        self.send = send
        if not hasattr(plant, "arm"):
            plant.add("arm", arm_module.Arm(config))
        self.arm = plant.arm
        self.drives = [SimDrive(j, joint.node, joint.scale.counts_per_rad) for j, joint in enumerate(config.joints)]
        self.by_node = {d.node: d for d in self.drives}
        self.master_heartbeat_cob = c.COB_HEARTBEAT + config.master_node_id
        self._handlers: dict[int, Callable[[bytes], None]] = {c.COB_NMT: self._on_nmt, c.COB_SYNC: self._on_sync}
        for d in self.drives:
            self._handlers[c.COB_RPDO1 + d.node] = lambda data, d=d: self._on_rpdo1(d, data)
            self._handlers[c.COB_SDO_RX + d.node] = lambda data, d=d: self._on_sdo(d, data)
        self._handlers[self.master_heartbeat_cob] = self._on_master_heartbeat
        self._powered = True
        self._sto = False
        self._rng = random.Random(0x402)
        self.frame_loss_probability = 0.0
        self.bus_off = False
        self.frames_in = 0
        self.frames_out = 0
        self.syncs = 0

    # ------------------------------------------------------------------ I/O
    def boot(self) -> None:
        """Power-up: every node sends its boot-up message and is pre-operational."""
        for d in self.drives:
            d.reset_communication()
            self._send(c.COB_HEARTBEAT + d.node, b"\x00")

    def _send(self, cob_id: int, data: bytes) -> None:
        if self.bus_off or not self._powered:
            return
        if self.frame_loss_probability and self._rng.random() < self.frame_loss_probability:
            return
        self.frames_out += 1
        self.send(cob_id, data)

    def handle(self, cob_id: int, data: bytes) -> None:
        """One frame from the bus."""
        if self.bus_off or not self._powered:
            return
        if self.frame_loss_probability and self._rng.random() < self.frame_loss_probability:
            return
        handler = self._handlers.get(cob_id)
        if handler is not None:
            self.frames_in += 1
            handler(data)

    # ------------------------------------------------------------------ NMT
    def _on_nmt(self, data: bytes) -> None:
        if len(data) != 2:
            return
        command, node = data[0], data[1]
        for d in self.drives if node == 0 else [self.by_node[node]] if node in self.by_node else []:
            if command == c.NMT_START:
                d.nmt = "op"
            elif command == c.NMT_STOP:
                d.nmt = "stopped"
            elif command == c.NMT_PRE_OPERATIONAL:
                d.nmt = "pre"
            elif command in (c.NMT_RESET_NODE, c.NMT_RESET_COMMUNICATION):
                d.reset_communication()
                self._send(c.COB_HEARTBEAT + d.node, b"\x00")

    def _on_master_heartbeat(self, data: bytes) -> None:
        now = time.monotonic()
        for d in self.drives:
            d.master_seen_s = now
            d.master_lost = False

    # ------------------------------------------------------------ PDOs, SYNC
    def _on_rpdo1(self, d: SimDrive, data: bytes) -> None:
        if d.nmt != "op" or not d.pdo_enabled(c.RPDO1_COMMUNICATION) or len(data) != c.RPDO1_SIZE:
            return
        controlword, target, mode = struct.unpack("<Hib", data)
        # The 32-bit field goes to the object the master mapped there (0x607A or 0x60C1:01).
        ip_record = d.values[(c.RPDO1_MAPPING, 2)] == _IP_RECORD_ENTRY
        if not ip_record:
            d.rpdo_target_counts = target
        with self.plant.lock:
            self._set_mode(d, mode)
            self._apply_controlword(d, controlword)
        if ip_record:  # after bit 4: the frame that starts interpolation carries its first record
            d.ip_record_counts = target

    def _on_sync(self, data: bytes) -> None:
        self.syncs += 1
        arm = self.arm
        out = []
        with self.plant.lock:
            sto = self._estop_open()
            measured = arm.measured_rad()
            velocity = arm.velocity_rad_s
            for d in self.drives:
                if d.nmt != "op":
                    continue
                j = d.joint
                if sto and d.power_state == PowerState.OPERATION_ENABLED:
                    self._enter(d, PowerState.QUICK_STOP_ACTIVE)  # STO before any new target
                if d.power_state == PowerState.OPERATION_ENABLED and (
                    d.mode == c.MODE_CSP or (d.mode == c.MODE_IP and d.ip_active)
                ):
                    # CSP: the target of the last RPDO takes effect at this SYNC;
                    # IP (linear, CiA 402-2): the data record received before it.
                    counts = d.rpdo_target_counts if d.mode == c.MODE_CSP else d.ip_record_counts
                    new_target = counts / d.counts_per_rad + arm.encoder_zero_rad[j]
                    # As a real CSP drive: ramp to the new target over the
                    # interpolation period 0x60C2 (the master's cycle), then hold;
                    # not over the measured time between SYNCs, which jitters with
                    # scheduling on both sides of the bus.
                    arm.set_target(j, new_target, d.interpolation_period_s(), self.plant)
                d.sync_count += 1
                position_counts = round(measured[j] * d.counts_per_rad)
                if d.pdo_enabled(c.TPDO1_COMMUNICATION):
                    c.pack_tpdo1_into(d.tpdo1, self._statusword(d), position_counts, d.mode)
                    out.append((c.COB_TPDO1 + d.node, d.tpdo1))
                every = max(1, d.values[(c.TPDO2_COMMUNICATION, 2)])
                if d.pdo_enabled(c.TPDO2_COMMUNICATION) and every <= 240 and d.sync_count % every == 0:
                    c.pack_tpdo2_into(
                        d.tpdo2, round(velocity[j] * d.counts_per_rad), d.error_code, bool(arm.brake_engaged[j])
                    )
                    out.append((c.COB_TPDO2 + d.node, d.tpdo2))
        for cob_id, payload in out:
            self._send(cob_id, payload)

    def _statusword(self, d: SimDrive) -> int:
        j = d.joint
        arm = self.arm
        word = c.encode_state(d.power_state) | c.STATUS_REMOTE
        if abs(arm.target_rad[j] - arm.position_rad[j]) < 1e-3 and abs(arm.velocity_rad_s[j]) < 1e-2:
            word |= c.STATUS_TARGET_REACHED
        if d.mode == c.MODE_IP and d.ip_active:
            word |= c.STATUS_IP_MODE_ACTIVE
        if d.mode == c.MODE_HOMING:
            if d.homing_attained:
                word |= c.STATUS_HOMING_ATTAINED
            if d.homing_error:
                word |= c.STATUS_HOMING_ERROR
        if self._sto_active():
            word |= c.STATUS_STO_ACTIVE
        if arm.homed[j]:
            word |= c.STATUS_POSITION_VALID
        return word

    # -------------------------------------------------- power state machine
    def _estop_open(self) -> bool:
        """The E-stop chain as the drives' STO input sees it (as the coupler does)."""
        self._sto = not self.plant.safety.estop_healthy or self.plant.faults.active("estop") is not None
        return self._sto

    def _sto_active(self) -> bool:
        return self._sto  # refreshed every tick and every SYNC

    def _set_mode(self, d: SimDrive, mode: int) -> None:
        if mode == d.mode or mode not in _MODES:
            return
        d.mode = mode
        d.ip_active = False
        d.homing_active = d.homing_attained = d.homing_error = False
        if d.power_state == PowerState.OPERATION_ENABLED:
            self._hold(d)

    def _hold(self, d: SimDrive) -> None:
        """Follow the present position (no jump on enable or mode change)."""
        arm, j = self.arm, d.joint
        arm.hold(j)
        d.rpdo_target_counts = d.ip_record_counts = round(arm.measured_rad()[j] * d.counts_per_rad)

    def _apply_controlword(self, d: SimDrive, controlword: int) -> None:
        previous = d.last_controlword
        d.last_controlword = controlword
        state = d.power_state
        if state == PowerState.FAULT:
            if controlword & 0x80 and not previous & 0x80:  # transition 15 on the rising edge
                j = d.joint
                cause = self.plant.faults.active("drive_fault", node=d.node)
                if cause is None:
                    d.error_code = 0
                    self.arm.fault_code[j] = 0
                    d.power_state = PowerState.SWITCH_ON_DISABLED
            return
        command = c.command_of(controlword)
        new = c.apply_command(state, command, enable_allowed=not self._sto_active() and self.arm.power)
        if new != state:
            self._enter(d, new)
        ip_wanted = (d.power_state == PowerState.OPERATION_ENABLED and d.mode == c.MODE_IP
                     and bool(controlword & c.CONTROLWORD_ENABLE_IP_MODE))
        if ip_wanted != d.ip_active:
            d.ip_active = ip_wanted  # bit 4 edge: start (or halt) interpolating from the present position
            if d.power_state == PowerState.OPERATION_ENABLED:
                self._hold(d)
        if (
            d.power_state == PowerState.OPERATION_ENABLED
            and d.mode == c.MODE_HOMING
            and controlword & c.CONTROLWORD_HOMING_START
            and not previous & c.CONTROLWORD_HOMING_START
        ):
            self._start_homing(d)

    def _enter(self, d: SimDrive, new: PowerState) -> None:
        arm, j = self.arm, d.joint
        d.power_state = new
        d.ip_active = False  # bit 4 must be set again once operation is enabled
        d.transitions.append((self.syncs, new, time.monotonic()))
        if new == PowerState.OPERATION_ENABLED:
            self._hold(d)
        elif new == PowerState.QUICK_STOP_ACTIVE:
            arm.mode[j] = arm_module.MODE_QUICK_STOP
            d.homing_active = False
        else:
            arm.mode[j] = arm_module.MODE_OFF  # brake engages
            d.homing_active = False

    def _fault(self, d: SimDrive, code: int) -> None:
        if d.power_state == PowerState.FAULT:
            return
        d.error_code = code
        d.power_state = PowerState.FAULT
        d.ip_active = False
        d.transitions.append((self.syncs, PowerState.FAULT, time.monotonic()))
        self.arm.mode[d.joint] = arm_module.MODE_OFF
        d.homing_active = False
        # EMCY (CiA 301 7.2.7): error code, error register bit 0 (generic), 5 bytes manufacturer.
        self._send(c.COB_EMCY + d.node, struct.pack("<HB5x", code, 0x01))

    # -------------------------------------------------------------- homing
    def _start_homing(self, d: SimDrive) -> None:
        method = d.values[(c.HOMING_METHOD, 0)]
        d.homing_attained = d.homing_error = False
        j = d.joint
        if method in (c.HOMING_ON_CURRENT_POSITION, 35):
            self.arm.set_home(j, d.values[(c.HOME_OFFSET, 0)] / d.counts_per_rad)
            self._hold(d)
            d.homing_attained = True
        elif method == c.HOMING_ON_SWITCH:
            speed = d.values[(c.HOMING_SPEEDS, 1)] / d.counts_per_rad
            direction = -1.0 if self.arm.position_rad[j] > arm_module.HOME_SWITCH_RAD else 1.0
            self.arm.homing_velocity_rad_s[j] = direction * speed
            self.arm.mode[j] = arm_module.MODE_HOMING
            d.homing_active = True
        else:
            d.homing_error = True

    def _progress_homing(self, d: SimDrive) -> None:
        arm, j = self.arm, d.joint
        velocity = arm.homing_velocity_rad_s[j]
        # The arm stops on the switch edge itself (Arm.step): here the search only ends.
        side = arm.position_rad[j] - arm_module.HOME_SWITCH_RAD
        if (velocity < 0 and side <= 0) or (velocity > 0 and side >= 0):
            arm.set_home(j, d.values[(c.HOME_OFFSET, 0)] / d.counts_per_rad + arm.position_rad[j])
            self._hold(d)
            d.homing_active = False
            d.homing_attained = True

    # ---------------------------------------------------------------- tick
    def tick(self, now_s: float) -> None:
        """Time-driven behaviour: faults, E-stop, power, heartbeats (``now_s`` real)."""
        faults = self.plant.faults
        loss = faults.active("can_frame_loss")
        self.frame_loss_probability = float(loss.get("probability", 1.0)) if loss else 0.0
        self.bus_off = faults.active("can_bus_off") is not None
        heartbeats = []
        with self.plant.lock:
            arm = self.arm
            if arm.power != self._powered:
                self._powered = arm.power
                if arm.power:  # power back: a fresh boot, position not valid
                    for d in self.drives:
                        d.power_state = PowerState.SWITCH_ON_DISABLED
                        d.error_code = 0
                        d.mode = c.MODE_CSP
                        d.ip_active = False
                    self.boot()
                return
            if not self._powered:
                return
            sto = self._estop_open()
            for d in self.drives:
                j = d.joint
                if sto and d.power_state == PowerState.OPERATION_ENABLED:
                    self._enter(d, PowerState.QUICK_STOP_ACTIVE)  # STO-like: stop at once
                if d.power_state == PowerState.QUICK_STOP_ACTIVE and abs(arm.velocity_rad_s[j]) < 1e-3:
                    self._enter(d, PowerState.SWITCH_ON_DISABLED)  # 0x605A option 2: ramp, then disabled
                if arm.fault_code[j]:
                    self._fault(d, int(arm.fault_code[j]))
                injected = faults.active("drive_fault", node=d.node)
                if injected is not None and d.power_state != PowerState.FAULT:
                    self._fault(d, int(injected.get("code", DEFAULT_DRIVE_FAULT_CODE)))
                consumer = d.values[(c.CONSUMER_HEARTBEAT_TIME, 1)]
                timeout_s = (consumer & 0xFFFF) / 1000.0
                if (
                    timeout_s > 0
                    and d.master_seen_s is not None
                    and not d.master_lost
                    and now_s - d.master_seen_s > timeout_s
                ):
                    d.master_lost = True  # CiA 301 heartbeat event -> CiA 402 fault
                    if d.power_state in (PowerState.OPERATION_ENABLED, PowerState.QUICK_STOP_ACTIVE,
                                         PowerState.SWITCHED_ON, PowerState.READY_TO_SWITCH_ON):
                        self._fault(d, c.ERROR_HEARTBEAT)
                if d.homing_active:
                    self._progress_homing(d)
                producer_s = d.values[(c.PRODUCER_HEARTBEAT_TIME, 0)] / 1000.0
                if producer_s > 0 and now_s >= d.next_heartbeat_s:
                    d.next_heartbeat_s = now_s + producer_s
                    if faults.active("heartbeat_lost", node=d.node) is None:
                        heartbeats.append((c.COB_HEARTBEAT + d.node, bytes([_NMT_BYTE[d.nmt]])))
        for cob_id, payload in heartbeats:
            self._send(cob_id, payload)

    # ----------------------------------------------------------------- SDO
    def _on_sdo(self, d: SimDrive, data: bytes) -> None:
        if d.nmt == "stopped" or len(data) != 8:
            return
        command = data[0]
        index, subindex = struct.unpack_from("<HB", data, 1)
        ccs = command >> 5
        with self.plant.lock:
            if ccs == 2:  # initiate upload
                reply = self._sdo_upload(d, index, subindex)
            elif ccs == 1:  # initiate download
                if not command & 0x02:  # segmented download: every object here fits 4 bytes
                    reply = c.sdo_abort(index, subindex, ABORT_COMMAND)
                else:
                    size = 4 - ((command >> 2) & 0x03) if command & 0x01 else 4
                    reply = self._sdo_download(d, index, subindex, bytes(data[4 : 4 + size]))
            elif command == c.SDO_ABORT:
                return
            else:
                reply = c.sdo_abort(index, subindex, ABORT_COMMAND)
        self._send(c.COB_SDO_TX + d.node, reply)

    def _live_value(self, d: SimDrive, index: int, subindex: int) -> int | None:
        j = d.joint
        if index == c.STATUSWORD:
            return self._statusword(d)
        if index == c.POSITION_ACTUAL_VALUE:
            return round(self.arm.measured_rad()[j] * d.counts_per_rad)
        if index == c.VELOCITY_ACTUAL_VALUE:
            return round(self.arm.velocity_rad_s[j] * d.counts_per_rad)
        if index == c.ERROR_CODE:
            return d.error_code
        if index == c.MODES_OF_OPERATION_DISPLAY or index == c.MODES_OF_OPERATION:
            return d.mode
        if index == c.CONTROLWORD:
            return d.last_controlword
        if index == c.TARGET_POSITION:
            return d.rpdo_target_counts
        if index == c.INTERPOLATION_DATA_RECORD and subindex == 1:
            return d.ip_record_counts
        if index == c.BRAKE_ENGAGED:
            return int(bool(self.arm.brake_engaged[j]))
        if index == c.DIGITAL_OUTPUTS:
            return int(bool(self.arm.brake_engaged[j]))  # bit 0 "set brake" (CiA 402 0x60FE)
        if index == c.ERROR_REGISTER:
            return 0x01 if d.error_code else 0
        return None

    def _sdo_upload(self, d: SimDrive, index: int, subindex: int) -> bytes:
        entry = OBJECTS.get((index, subindex))
        if entry is None:
            return c.sdo_abort(index, subindex, ABORT_NO_OBJECT)
        value = self._live_value(d, index, subindex)
        if value is None:
            value = d.values[(index, subindex)]
        return c.sdo_expedited_upload_response(index, subindex, struct.pack(_FORMATS[entry.data_type], value))

    def _sdo_download(self, d: SimDrive, index: int, subindex: int, raw: bytes) -> bytes:
        entry = OBJECTS.get((index, subindex))
        if entry is None:
            return c.sdo_abort(index, subindex, ABORT_NO_OBJECT)
        if entry.access == "ro":
            return c.sdo_abort(index, subindex, ABORT_READ_ONLY)
        if len(raw) != entry.size:
            return c.sdo_abort(index, subindex, ABORT_LENGTH)
        value = struct.unpack(_FORMATS[entry.data_type], raw)[0]
        if index in (c.RPDO1_MAPPING, c.TPDO1_MAPPING, c.TPDO2_MAPPING):
            layouts = {c.RPDO1_MAPPING: (c.RPDO1_LAYOUT, c.RPDO1_LAYOUT_IP), c.TPDO1_MAPPING: (c.TPDO1_LAYOUT,),
                       c.TPDO2_MAPPING: (c.TPDO2_LAYOUT,)}[index]
            # The drive implements fixed layouts per PDO (RPDO1: the CSP or the
            # IP one); the master may clear and rewrite it (CiA 301 mapping
            # procedure), nothing else.
            size = len(layouts[0])
            if subindex == 0 and value not in (0, size):
                return c.sdo_abort(index, subindex, ABORT_MAPPING)
            if 1 <= subindex <= size and value not in {c.mapping_entry(*layout[subindex - 1]) for layout in layouts}:
                return c.sdo_abort(index, subindex, ABORT_MAPPING)
        if index == c.CONTROLWORD:
            self._apply_controlword(d, value)
        elif index == c.MODES_OF_OPERATION:
            if value not in _MODES:
                return c.sdo_abort(index, subindex, ABORT_RANGE)
            self._set_mode(d, value)
        elif index == c.INTERPOLATION_SUB_MODE_SELECT:
            if value != c.IP_SUB_MODE_LINEAR:
                return c.sdo_abort(index, subindex, ABORT_RANGE)  # linear interpolation only
        elif index == c.TARGET_POSITION:
            d.rpdo_target_counts = value
        elif index == c.INTERPOLATION_DATA_RECORD:
            d.ip_record_counts = value
        elif index == c.FOLLOWING_ERROR_WINDOW:
            self.arm.following_window_rad[d.joint] = value / d.counts_per_rad
        elif index == c.PRODUCER_HEARTBEAT_TIME:
            d.next_heartbeat_s = 0.0
        d.values[(index, subindex)] = value
        return c.sdo_download_response(index, subindex)

