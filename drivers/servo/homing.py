"""Drive-side homing of one joint (CiA 402 homing mode 6, objects 0x6098, 0x607C, 0x6099)."""

from __future__ import annotations

import math
import time

from drivers.errors import CommandRefusedError, DeviceFaultError, DriverError, DriverTimeoutError
from drivers.servo import cia402
from drivers.servo.cia402 import PowerState


class DriveHoming:
    """Homing of :class:`~drivers.servo.link.ServoLink` (a part of it: the state
    and the waits it uses are the link's)."""

    def home(
        self,
        joint: str,
        *,
        method: int = cia402.HOMING_ON_CURRENT_POSITION,
        offset_rad: float = 0.0,
        speed_rad_s: float = 0.1,
        timeout_s: float = 30.0,
    ) -> None:
        """Drive-side homing of one enabled joint (CiA 402 homing mode 6).

        Writes 0x6098 (method), 0x607C (home offset) and 0x6099:01 (search
        speed), switches to mode 6, raises controlword bit 4 and waits for
        statusword bit 12 (attained) or bit 13 (error); then back to the
        joint's configured mode (CSP or IP).
        A quick stop, STO or disable during the search fails it at once
        (DeviceFaultError), not at ``timeout_s``.
        """
        (j,) = self._joint_indexes([joint])
        deadline = time.monotonic() + self._check_timeout(timeout_s)
        if not math.isfinite(offset_rad) or not (math.isfinite(speed_rad_s) and speed_rad_s > 0):
            raise ValueError(f"home {joint}: offset_rad must be finite and speed_rad_s positive")
        with self._lock:
            if self._source is not None:
                raise CommandRefusedError(f"cannot home {joint} while a stream is running")
            self._require_connected([j])
            if self._state(j) != PowerState.OPERATION_ENABLED:
                raise CommandRefusedError(f"cannot home {joint}: joint is {self._state(j).name}, enable it first")
        scale = self._scales[j]
        speed = max(1, round(speed_rad_s * scale.counts_per_rad))
        for index, subindex, data in (
            (cia402.HOMING_METHOD, 0, int(method).to_bytes(1, "little", signed=True)),
            (cia402.HOME_OFFSET, 0, scale.rad_to_counts(offset_rad).to_bytes(4, "little", signed=True)),
            (cia402.HOMING_SPEEDS, 1, speed.to_bytes(4, "little")),
        ):
            if time.monotonic() >= deadline:
                raise DriverTimeoutError(f"home {joint}: timeout_s spent before the homing parameters were written",
                                         device=self.device)
            self._write_object(j, index, subindex, data, self._remaining(deadline))
        failure: DriverError | None = None
        try:
            with self._lock:
                self._mode[j] = cia402.MODE_HOMING
            self._wait(lambda: self._mode_display[j] == cia402.MODE_HOMING, deadline, "homing mode", [j], True,
                       require_enabled=True)
            with self._lock:
                self._homing_start[j] = True
            self._wait(
                lambda: self._mode_display[j] == cia402.MODE_HOMING
                and self._statusword[j] & (cia402.STATUS_HOMING_ATTAINED | cia402.STATUS_HOMING_ERROR),
                deadline,
                "homing attained",
                [j],
                True,
                require_enabled=True,
            )
            if self._statusword[j] & cia402.STATUS_HOMING_ERROR:
                raise DeviceFaultError(f"joint {joint}: homing error (statusword bit 13)", device=self.device)
        except DriverError as err:
            failure = err
        finally:
            with self._lock:
                self._homing_start[j] = False
                self._mode[j] = self._operating_mode[j]
        if failure is not None:
            raise failure  # the configured mode is requested; the next cycles switch the drive back
        self._wait(lambda: self._mode_display[j] == self._operating_mode[j] and self._mode_ready(j), deadline,
                   "back to the configured mode (CSP or IP)", [j], True)
        self.log.info("joint homed", joint=joint, method=method)
