"""No action without its record: the health of the folders the daemon writes.

The audit log and the item ledger are the cell's record of what it did.  When
either cannot be written -- a write failed, or the filesystem is down to its
last :func:`watermarks` bytes -- the guard *trips*:

1. the control API refuses every command that changes the cell (stopping,
   aborting and the E-stop still work: ``ControlServer`` asks :meth:`StorageGuard.problem`);
2. the cell is brought to a safe stop (PackML Abort, unless already aborting
   or aborted);
3. ``cellctl status`` lists ``disk full: …`` (or ``storage failed: …``) first
   in its attention list and the stack light's red lamp is switched on (and
   on again at every check while tripped);
4. it clears by itself once every folder has room again *and* a probe file
   can be written and fsync'd there; then the operator clears and resets.

Before that, below the warning watermark, ``status`` warns (the cell runs on).

Watermarks scale with the filesystem (a 4 GB card and a 1 TB disk both get a
sensible margin): stop below ``min(STOP_FREE_BYTES, 2 %)`` free, resume above
twice that, warn below ``min(WARN_FREE_BYTES, 10 %)``.

>>> watermarks(8 * 2**20)          # an 8 MiB filesystem: (stop, resume, warn)
(167772, 335544, 838860)
>>> watermarks(2**40) == (STOP_FREE_BYTES, 2 * STOP_FREE_BYTES, WARN_FREE_BYTES)
True
"""

from __future__ import annotations

import errno
import os
import tempfile
import threading
from pathlib import Path
from typing import Any, Callable, Iterable

from cellctl.logs import get_logger

log = get_logger("daemon.storage")

STOP_FREE_BYTES = 16 * 2**20
WARN_FREE_BYTES = 512 * 2**20
CHECK_EVERY_S = 1.0
PROBE_BYTES = 4096
_FULL = (errno.ENOSPC, errno.EDQUOT)
_STOPPED = ("Aborting", "Aborted")


def watermarks(total_bytes: int) -> tuple[int, int, int]:
    """``(stop, resume, warn)`` free-byte levels for a filesystem of ``total_bytes``."""
    stop = min(STOP_FREE_BYTES, total_bytes * 2 // 100)
    return stop, 2 * stop, min(WARN_FREE_BYTES, total_bytes * 10 // 100)


def free_space(folder: Path) -> tuple[int, int, int]:
    """``(free bytes for us, total bytes, free inodes)`` of ``folder``'s filesystem."""
    info = os.statvfs(folder)
    return info.f_bavail * info.f_frsize, info.f_blocks * info.f_frsize, info.f_favail


def _size(n: int) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} bytes"


class StorageGuard:
    """Trips when ``folders`` (``{what: folder}``) cannot take the records."""

    def __init__(self, folders: dict[str, Path], *, safe_stop: Callable[[str], None] | None = None,
                 light: Callable[[bool], None] | None = None,
                 failure_counters: Iterable[Callable[[], int]] = (), check_every_s: float = CHECK_EVERY_S) -> None:
        self.folders = {what: Path(folder) for what, folder in folders.items()}
        self.safe_stop = safe_stop
        self.light = light
        self.failure_counters = list(failure_counters)
        self.check_every_s = check_every_s
        self._lock = threading.Lock()
        self._problem = ""
        self._warnings: list[str] = []
        self._free: dict[str, int] = {}
        self._failures_seen = self._failures()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- what the server and status read ------------------------------------

    def problem(self) -> str:
        """Why commands that change the cell are refused now ("" when they are not)."""
        with self._lock:
            return self._problem

    def status(self) -> dict[str, Any]:
        with self._lock:
            return {"ok": not self._problem, "problem": self._problem, "warnings": list(self._warnings),
                    "free_bytes": dict(self._free), "stack_light": "red" if self._problem else "off"}

    def attention(self) -> list[dict[str, str]]:
        """Findings for the ``status`` attention list (the trip first)."""
        with self._lock:
            problem, warnings = self._problem, list(self._warnings)
        out = []
        if problem:
            out.append({"what": f"{problem}. The cell was stopped (Abort) and refuses commands that change it, "
                                "because it cannot record them.",
                        "do": "Free space on that filesystem (or fix the disk); the daemon resumes by itself "
                              "when it can write there again, then `cellctl clear`, `cellctl reset` and "
                              "`cellctl start`. Stop, abort and E-stop work meanwhile."})
        for warning in warnings:
            out.append({"what": warning, "do": "Free space there before it fills: at the stop watermark the "
                                               "cell stops and refuses commands until it has room."})
        return out

    # -- reports ---------------------------------------------------------------

    def failed(self, what: str, err: OSError) -> None:
        """A write of ``what`` failed: trip now (the caller's command waits for it)."""
        kind = "disk full" if err.errno in _FULL else "storage failed"
        self._trip(f"{kind}: {what}: {err.strerror or err}")

    def check(self) -> None:
        """One look at every folder (the guard's thread calls this every ``check_every_s``)."""
        warnings, free_by_what, full = [], {}, ""
        for what, folder in self.folders.items():
            try:
                free, total, inodes = free_space(folder)
            except OSError as err:
                full = full or f"storage failed: {what} folder {folder}: {err.strerror}"
                continue
            stop, resume, warn = watermarks(total)
            free_by_what[what] = free
            limit = resume if self.problem() else stop
            if free < limit or inodes == 0:
                full = full or (f"disk full: {what} folder {folder}: {_size(free)} free"
                                + (" (no inodes)" if inodes == 0 else ""))
            elif free < warn:
                warnings.append(f"low disk space: {what} folder {folder}: {_size(free)} free "
                                f"(the cell stops below {_size(stop)})")
        failures = self._failures()
        if failures > self._failures_seen:
            self._failures_seen = failures
            full = full or "storage failed: the ledger could not record a transition (transition_not_recorded)"
        with self._lock:
            self._warnings, self._free = warnings, free_by_what
            tripped = bool(self._problem)
        if full:
            if tripped:
                self._set_light(True)  # again: the Abort's safe outputs may have switched it off
            else:
                self._trip(full)
            return
        if tripped:
            probe_error = self._probe()
            if probe_error:
                with self._lock:
                    self._problem = probe_error
                self._set_light(True)
                return
            self._clear()

    # -- lifecycle -----------------------------------------------------------------

    def start(self) -> "StorageGuard":
        self.check()
        self._thread = threading.Thread(target=self._run, name="cellctl-storage-guard", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None

    def _run(self) -> None:
        while not self._stop.wait(self.check_every_s):
            try:
                self.check()
            except Exception as err:  # the guard must outlive one odd statvfs
                log.error("storage check failed", error=repr(err))

    # -- inside --------------------------------------------------------------------

    def _failures(self) -> int:
        return sum(int(counter()) for counter in self.failure_counters)

    def _probe(self) -> str:
        """"" when a small file can be written and fsync'd in every folder."""
        for what, folder in self.folders.items():
            try:
                with tempfile.NamedTemporaryFile(dir=folder, prefix=".cellctl-probe-") as probe:
                    probe.write(b"\0" * PROBE_BYTES)
                    probe.flush()
                    os.fsync(probe.fileno())
            except OSError as err:
                kind = "disk full" if err.errno in _FULL else "storage failed"
                return f"{kind}: {what} folder {folder}: {err.strerror}"
        return ""

    def _trip(self, problem: str) -> None:
        with self._lock:
            first = not self._problem
            self._problem = problem
        if not first:
            return
        log.error("records cannot be written: cell stopped, commands refused", problem=problem)
        if self.safe_stop is not None:
            try:
                self.safe_stop(problem)
            except Exception as err:  # the refusal of commands stands either way
                log.error("safe stop after a storage failure failed", error=str(err))
        self._set_light(True)  # after the Abort, whose safe outputs switch the lamps off

    def _clear(self) -> None:
        with self._lock:
            problem, self._problem = self._problem, ""
        log.warning("records can be written again: commands accepted", was=problem)
        self._set_light(False)

    def _set_light(self, on: bool) -> None:
        if self.light is None:
            return
        try:
            self.light(on)
        except Exception as err:
            log.error("cannot switch the stack light", error=str(err))


def _red_lamp(controller: Any) -> Callable[[bool], None] | None:
    """The stack light's red lamp (output ``light_red``) of the controller's I/O coupler, or None (dry run)."""
    for holder in (getattr(controller, "cell", None), controller):
        devices = getattr(holder, "devices", None)
        if devices is None:
            continue
        io = getattr(devices, "io", devices)
        if hasattr(io, "set_output"):
            return lambda on: io.set_output("light_red", on)
    return None


def guard_daemon(controller: Any, audit: Any, ledger_path: Path | None, *,
                 recorders: Iterable[Any] = ()) -> StorageGuard:
    """The daemon's guard over its audit log and ledger, started.

    Safe stop through the controller's public API (``status()``,
    ``command("abort")``); the red lamp through the I/O coupler's ``set_output``."""
    folders = {"audit log": Path(audit.path).parent}
    if ledger_path is not None:
        folders["ledger"] = Path(ledger_path).parent

    def safe_stop(reason: str) -> None:
        if controller.status()["state"] not in _STOPPED:
            controller.command("abort", source="storage")

    light = _red_lamp(controller)
    counters = [lambda r=r: r.failures for r in recorders if r is not None]
    guard = StorageGuard(folders, safe_stop=safe_stop, light=light, failure_counters=counters)
    audit.on_error = guard.failed
    return guard.start()
