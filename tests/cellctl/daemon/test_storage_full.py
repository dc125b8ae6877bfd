"""No action without its record: the daemon with its audit log and ledger on a
small tmpfs that the test fills (root: mount), and the storage guard alone."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import time
from pathlib import Path

import pytest

from cellctl.daemon import storage
from cellctl.daemon.storage import StorageGuard
from tests.cellctl.daemon.conftest import Daemon

TMPFS_BYTES = 8 * 2**20


@pytest.fixture
def small_disk(tmp_path):
    mount = tmp_path / "small"
    mount.mkdir()
    result = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={TMPFS_BYTES},mode=0755", "tmpfs", str(mount)],
                            capture_output=True, text=True)
    if result.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here (needs root and CAP_SYS_ADMIN): {result.stderr.strip()}")
    try:
        yield mount
    finally:
        subprocess.run(["umount", "-l", str(mount)], check=False)


def _fill(folder: Path, leave_bytes: int = 0) -> Path:
    """Write a filler file until the filesystem has ``leave_bytes`` free (or is full)."""
    filler = folder / "filler.bin"
    chunk = b"\xa5" * 65536
    with open(filler, "ab") as out:
        while True:
            info = os.statvfs(folder)
            free = info.f_bavail * info.f_frsize
            if free <= leave_bytes:
                break
            try:
                out.write(chunk[: max(4096, min(len(chunk), free - leave_bytes))])
                out.flush()
            except OSError as err:
                assert err.errno == errno.ENOSPC
                break
    return filler


def _json(result: subprocess.CompletedProcess) -> dict:
    return json.loads(result.stdout.splitlines()[-1])


def _status(daemon: Daemon) -> dict:
    result = daemon.cli("status", "--json")
    assert result.returncode == 0, result.stderr
    return _json(result)


def _wait_status(daemon: Daemon, predicate, timeout_s: float = 10.0) -> dict:
    deadline = time.monotonic() + timeout_s
    while True:
        status = _status(daemon)
        if predicate(status) or time.monotonic() > deadline:
            return status
        time.sleep(0.3)


def test_a_full_disk_refuses_state_changes_stops_the_cell_and_resumes_when_there_is_room(
        tmp_path, socket_folder, small_disk):
    daemon = Daemon(tmp_path, socket_folder,
                    extra=("--audit", str(small_disk / "audit.jsonl"), "--ledger", str(small_disk / "ledger.sqlite")))
    try:
        assert daemon.cli("reset", "--json").returncode == 0  # Idle: the machine could start
        # Below the warning watermark the cell runs on and says so.
        _, _, warn = storage.watermarks(TMPFS_BYTES)
        filler = _fill(small_disk, leave_bytes=warn // 2)
        status = _wait_status(daemon, lambda s: s.get("storage", {}).get("warnings"))
        assert status["storage"]["ok"] and "low disk space: audit log folder" in status["storage"]["warnings"][0]
        assert status["state"] == "Idle"
        # Full: no state change without its record.
        _fill(small_disk)
        status = _wait_status(daemon, lambda s: not s.get("storage", {}).get("ok", True))
        start = daemon.cli("start", "--json")
        assert start.returncode != 0
        assert "disk full: " in start.stderr and "refused until its records can be written" in start.stderr
        status = _wait_status(daemon, lambda s: s["state"] == "Aborted")
        assert status["state"] == "Aborted"  # brought to a safe stop
        assert status["attention"][0]["what"].startswith("disk full: ")
        assert status["storage"]["stack_light"] == "red"
        # Stopping is never refused.
        assert daemon.cli("estop", "--json").returncode == 0
        # Room again: the daemon resumes by itself; the operator clears and resets.
        filler.unlink()
        status = _wait_status(daemon, lambda s: s.get("storage", {}).get("ok"))
        assert status["storage"]["ok"] and status["storage"]["stack_light"] == "off"
        assert not any(f["what"].startswith("disk full") for f in status["attention"])
        assert daemon.cli("clear", "--json").returncode == 0
        assert _json(daemon.cli("reset", "--json"))["state"] == "Idle"
        audit = [json.loads(line) for line in (small_disk / "audit.jsonl").read_text().splitlines()]
        assert any(e["command"].get("cmd") == "reset" and e["outcome"] == "accepted" for e in audit[-3:])
    finally:
        daemon.stop()


class _Stops:
    def __init__(self) -> None:
        self.stops: list[str] = []
        self.light: list[bool] = []


def test_the_guard_trips_on_a_failed_write_once_and_clears_only_when_a_probe_can_be_written(tmp_path, monkeypatch):
    seen = _Stops()
    guard = StorageGuard({"audit log": tmp_path}, safe_stop=seen.stops.append, light=seen.light.append)
    guard.check()
    assert guard.problem() == "" and guard.status()["stack_light"] == "off"
    guard.failed("audit log /x/audit.jsonl", OSError(errno.ENOSPC, "No space left on device"))
    guard.failed("audit log /x/audit.jsonl", OSError(errno.ENOSPC, "No space left on device"))
    assert guard.problem() == "disk full: audit log /x/audit.jsonl: No space left on device"
    assert seen.stops == [guard.problem()] and seen.light == [True]
    assert guard.attention()[0]["what"].startswith("disk full: audit log")
    # Room on the filesystem, but a probe cannot be written: still tripped.
    monkeypatch.setattr(StorageGuard, "_probe", lambda self: "storage failed: audit log folder: Read-only file system")
    guard.check()
    assert guard.problem().startswith("storage failed") and seen.light == [True, True]  # kept on
    monkeypatch.undo()
    guard.check()
    assert guard.problem() == "" and seen.light == [True, True, False] and len(seen.stops) == 1


def test_a_transition_the_ledger_could_not_record_trips_the_guard(tmp_path):
    class Recorder:
        failures = 0

    recorder = Recorder()
    guard = StorageGuard({"ledger": tmp_path}, failure_counters=[lambda: recorder.failures])
    guard.check()
    assert guard.problem() == ""
    recorder.failures = 1
    guard.check()
    assert "transition_not_recorded" in guard.problem()


def test_on_the_simulated_cell_a_full_disk_aborts_and_lights_the_red_lamp(tmp_path, socket_folder, small_disk):
    """The whole cell over its real protocols: the lamp is the I/O coupler's coil, read back over Modbus."""
    from tests.cellctl.daemon.conftest import SimCell, cli_json

    cell = SimCell(tmp_path / "sim")
    daemon = None
    try:
        daemon = cell.daemon(tmp_path / "daemon", socket_folder,
                             extra=("--audit", str(small_disk / "audit.jsonl"),
                                    "--ledger", str(small_disk / "ledger.sqlite")))
        assert cli_json(daemon.cli("mode", "production", "--json", timeout_s=60))["outcome"] == "done"
        assert cli_json(daemon.cli("reset", "--json", timeout_s=60))["outcome"] == "done"
        assert cli_json(daemon.cli("io", "--json"))["outputs"]["light_red"] is False
        filler = _fill(small_disk)
        status = _wait_status(daemon, lambda s: s["state"] == "Aborted" and not s["storage"]["ok"], timeout_s=30)
        assert status["attention"][0]["what"].startswith("disk full: ")
        lamp = _wait_status(daemon, lambda s: True)  # one more look after the Abort's safe outputs
        assert lamp["storage"]["stack_light"] == "red"
        deadline = time.monotonic() + 10
        while not cli_json(daemon.cli("io", "--json"))["outputs"]["light_red"]:
            assert time.monotonic() < deadline, "the red lamp's coil stayed off"
            time.sleep(0.5)
        filler.unlink()
        _wait_status(daemon, lambda s: s["storage"]["ok"], timeout_s=15)
        deadline = time.monotonic() + 10
        while cli_json(daemon.cli("io", "--json"))["outputs"]["light_red"]:
            assert time.monotonic() < deadline, "the red lamp stayed on after the disk had room"
            time.sleep(0.5)
    finally:
        if daemon is not None:
            daemon.stop()
        cell.close()
