"""systemd/cellctl.service: ``systemd-analyze verify``, the offline security
exposure (target ≤ 1.5, the figure docs/install.md quotes), the names it
shares with the docs, its system-call filter against what OpenCV's camera
path does (traced with strace), and why it cannot have MemoryDenyWriteExecute
(numba's JIT, refused under it)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]
UNIT = REPO / "systemd" / "cellctl.service"
ANALYZE = shutil.which("systemd-analyze")

pytestmark = pytest.mark.skipif(ANALYZE is None, reason="systemd-analyze is not installed")


def test_the_unit_verifies(tmp_path):
    # verify checks that ExecStart exists: point it at this checkout's entry point.
    local = tmp_path / "cellctl.service"
    local.write_text(UNIT.read_text().replace("/opt/cellctl/venv/bin/cellctl", str(Path(sys.executable).with_name("cellctl"))))
    result = subprocess.run([ANALYZE, "verify", str(local)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "cellctl.service" not in result.stderr, result.stderr


def test_the_exposure_score_is_at_most_1_5_and_matches_the_install_guide():
    result = subprocess.run([ANALYZE, "security", "--offline=true", str(UNIT)],
                            capture_output=True, text=True, timeout=60)
    match = re.search(r"Overall exposure level for cellctl\.service: (\d+\.\d)", result.stdout)
    assert match, result.stdout[-500:] + result.stderr
    score = float(match.group(1))
    assert score <= 1.5
    guide = (REPO / "docs" / "install.md").read_text()
    assert f"exposure level {score}" in guide, "docs/install.md quotes another exposure score"


def test_the_unit_has_the_required_settings():
    text = UNIT.read_text()
    for line in ("Type=notify", "User=cellctl", "ProtectSystem=strict", "StateDirectory=cellctl",
                 "RuntimeDirectory=cellctl", "DevicePolicy=closed", "Restart=on-failure", "NoNewPrivileges=yes"):
        assert re.search(rf"^{re.escape(line)}$", text, re.M), line
    assert re.search(r"^WatchdogSec=\d+", text, re.M)
    assert re.search(r"^DeviceAllow=char-ttyUSB rw$", text, re.M)
    families = re.search(r"^RestrictAddressFamilies=(.*)$", text, re.M).group(1).split()
    # AF_INET6: a device or metrics address that is IPv6, or a name resolving to ::1.
    assert {"AF_UNIX", "AF_INET", "AF_INET6"} <= set(families)
    dropin = (REPO / "systemd" / "socketcan.conf").read_text()
    assert re.search(r"^RestrictAddressFamilies=AF_CAN$", dropin, re.M)  # socketcan, added by the drop-in
    assert "PrivateUsers=yes" not in text  # SO_PEERCRED needs the real uids


def test_the_ledger_and_other_paths_are_the_same_in_the_unit_and_the_install_guide():
    text = UNIT.read_text()
    guide = (REPO / "docs" / "install.md").read_text()
    for option in ("--ledger", "--socket", "--audit", "--config"):
        path = re.search(rf"{option} (\S+)", text).group(1)
        assert path in guide, f"docs/install.md does not name the unit's {option} {path}"
    ledger = re.search(r"--ledger (\S+)", text).group(1)
    named = set(re.findall(r"/var/lib/cellctl/[\w.]+", guide))
    assert named == {ledger}, f"docs/install.md names {sorted(named)}, the unit {ledger}"


STRACE = shutil.which("strace")
# System calls outside the unit's filter that the camera path may make, each
# checked to be harmless when refused: mbind (OpenBLAS's NUMA placement hint).
TOLERATED_OUTSIDE = {"mbind"}

# The camera path of drivers/camera/opencv.py with OpenCV alone: a video file
# through CAP_ANY (FFmpeg), a V4L2 device that is not there, a still image,
# and OpenCV's thread pool (parallel_for) on a frame.
CAMERA_SNIPPET = """
import sys, cv2, numpy as np
video, still = sys.argv[1], sys.argv[2]
params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 2000, cv2.CAP_PROP_READ_TIMEOUT_MSEC, 2000]
capture = cv2.VideoCapture(video, cv2.CAP_ANY, params)
assert capture.isOpened()
frames = 0
while True:
    ok, frame = capture.read()
    if not ok:
        break
    frames += 1
    cv2.GaussianBlur(cv2.resize(frame, (1280, 960)), (31, 31), 5)
capture.set(cv2.CAP_PROP_POS_FRAMES, 0)
capture.release()
missing = cv2.VideoCapture("/dev/video97", cv2.CAP_V4L2, params)
assert not missing.isOpened()
missing.release()
assert cv2.imread(still, cv2.IMREAD_COLOR) is not None
print("frames", frames, "threads", cv2.getNumThreads())
"""


def _expand(group: str, seen: set[str] | None = None) -> set[str]:
    """The system calls of a systemd syscall group, nested groups expanded."""
    seen = set() if seen is None else seen
    if group in seen:
        return set()
    seen.add(group)
    listing = subprocess.run([ANALYZE, "syscall-filter", group], capture_output=True, text=True, timeout=60)
    assert listing.returncode == 0, listing.stderr
    names: set[str] = set()
    for line in listing.stdout.splitlines()[1:]:
        item = line.strip()
        if not item or item.startswith("#"):
            continue
        names |= _expand(item, seen) if item.startswith("@") else {item}
    return names


def _unit_filter() -> set[str]:
    """The system calls the unit's SystemCallFilter= lines allow (allow list, then deny lists)."""
    allowed: set[str] | None = None
    for value in re.findall(r"^SystemCallFilter=(.*)$", UNIT.read_text(), re.M):
        deny = value.startswith("~")
        names: set[str] = set()
        for item in value.lstrip("~").split():
            names |= _expand(item) if item.startswith("@") else {item}
        if deny:
            allowed = (allowed or set()) - names
        else:
            allowed = (allowed or set()) | names
    assert allowed, "the unit has no SystemCallFilter="
    return allowed


@pytest.mark.skipif(STRACE is None, reason="strace is not installed (apt-get install strace)")
def test_the_camera_path_stays_inside_the_units_syscall_filter(tmp_path):
    import cv2
    import numpy as np

    video, still = tmp_path / "clip.avi", tmp_path / "still.png"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, (320, 240))
    for i in range(6):
        writer.write(np.full((240, 320, 3), 40 * i, np.uint8))
    writer.release()
    cv2.imwrite(str(still), np.full((48, 64, 3), 90, np.uint8))
    trace = tmp_path / "trace.txt"
    script = tmp_path / "camera.py"
    script.write_text(CAMERA_SNIPPET)
    run = subprocess.run([STRACE, "-f", "-qq", "-o", str(trace), sys.executable, str(script), str(video), str(still)],
                         capture_output=True, text=True, timeout=120)
    if run.returncode != 0 and "ptrace" in run.stderr:
        pytest.skip(f"strace cannot trace here: {run.stderr.strip()[:200]}")
    assert run.returncode == 0 and "frames 6" in run.stdout, run.stderr[-2000:]
    calls: dict[str, str] = {}
    for line in trace.read_text().splitlines():
        match = re.match(r"^\d+\s+([a-z_][a-z0-9_]*)\((.*)", line)
        if match:
            calls.setdefault(match.group(1), line)
            name, args = match.groups()
            if name == "socket":
                family = re.match(r"(AF_\w+)", args)
                families = re.search(r"^RestrictAddressFamilies=(.*)$", UNIT.read_text(), re.M).group(1).split()
                assert family is None or family.group(1) in families, line
    assert len(calls) > 30, "the trace caught almost nothing"
    allowed = _unit_filter()
    assert {"openat", "read", "mmap", "ioctl"} <= allowed  # the groups expanded
    # Calls outside the filter get EPERM in the unit (SystemCallErrorNumber=EPERM): the
    # camera path must still work when they do.  Seen with OpenCV 4.x wheels: mbind, the
    # NUMA hint of OpenBLAS's allocator (@resources), whose result it ignores.
    outside = sorted(set(calls) - allowed)
    assert set(outside) <= TOLERATED_OUTSIDE, {name: calls[name] for name in outside}
    if outside:
        again = subprocess.run([STRACE, "-f", "-qq", "-o", "/dev/null", "-e", f"inject={','.join(outside)}:error=EPERM",
                                sys.executable, str(script), str(video), str(still)],
                               capture_output=True, text=True, timeout=120)
        assert again.returncode == 0 and again.stdout == run.stdout, again.stderr[-2000:]


STREAMER_UNIT = REPO / "systemd" / "cellctl-streamer.service"


def verified_exposure(unit: Path, tmp_path: Path) -> str:
    """``systemd-analyze verify`` passes for ``unit`` (ExecStart pointed at this checkout's
    entry point); its offline exposure score, at most the daemon's unit's 1.4."""
    local = tmp_path / unit.name
    local.write_text(unit.read_text().replace("/opt/cellctl/venv/bin/cellctl",
                                              str(Path(sys.executable).with_name("cellctl"))))
    result = subprocess.run([ANALYZE, "verify", str(local)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0 and unit.name not in result.stderr, result.stderr
    result = subprocess.run([ANALYZE, "security", "--offline=true", str(unit)],
                            capture_output=True, text=True, timeout=60)
    match = re.search(rf"Overall exposure level for {re.escape(unit.name)}: (\d+\.\d)", result.stdout)
    assert match, result.stdout[-500:] + result.stderr
    assert float(match.group(1)) <= 1.4  # never looser than the daemon's unit
    return match.group(1)


def test_the_streamer_unit_verifies_and_its_exposure_is_quoted_in_the_servo_timing_doc(tmp_path):
    score = verified_exposure(STREAMER_UNIT, tmp_path)
    assert f"cellctl-streamer.service: exposure level {score}" in (REPO / "docs" / "servo-timing.md").read_text()


def test_the_streamer_unit_grants_real_time_and_nothing_else_beyond_the_daemons_hardening():
    text = STREAMER_UNIT.read_text()
    for line in ("CPUSchedulingPolicy=fifo", "User=cellctl", "ProtectSystem=strict", "NoNewPrivileges=yes",
                 "RuntimeDirectory=cellctl-streamer", "DevicePolicy=closed", "Restart=on-failure",
                 "PrivateNetwork=yes", "RestrictAddressFamilies=AF_UNIX", "CapabilityBoundingSet="):
        assert re.search(rf"^{re.escape(line)}$", text, re.M), line
    assert re.search(r"^LimitRTPRIO=\d+$", text, re.M) and re.search(r"^LimitMEMLOCK=\S+$", text, re.M)
    assert not re.search(r"^RestrictRealtime=yes$", text, re.M)  # the one protection it must not have
    daemon = UNIT.read_text()
    assert re.search(r"^RestrictRealtime=yes$", daemon, re.M)  # the daemon keeps it: only the streamer is real time


JIT_SNIPPET = """
import ctypes, sys
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl(65, 1, 0, 0, 0) != 0:  # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN (Linux 6.3+)
    print("no-mdwe"); sys.exit(0)
try:
    from cellctl.vision import kernels  # numba's llvmlite checks that it can JIT when loaded
    import numba
    numba.njit(lambda x: x + 1)(1)
except Exception as err:
    print("refused:", type(err).__name__, err)
else:
    print("compiled")
"""


def test_the_daemon_unit_has_no_memory_deny_write_execute_because_numba_cannot_jit_under_it(tmp_path):
    """MemoryDenyWriteExecute refuses memory that gains PROT_EXEC, which LLVM's JIT
    needs: under the kernel's own form of it (prctl PR_SET_MDWE) numba cannot
    compile, so the daemon (the recognizer's kernels) must run without it; the
    streamer (no JIT) keeps it."""
    script = tmp_path / "jit.py"
    script.write_text(JIT_SNIPPET)
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=REPO)
    if result.stdout.startswith("no-mdwe"):
        pytest.skip("this kernel has no PR_SET_MDWE (Linux 6.3+)")
    assert result.stdout.startswith("refused:") and "executable memory" in result.stdout, result.stdout + result.stderr
    assert not re.search(r"^MemoryDenyWriteExecute=yes$", UNIT.read_text(), re.M)
    assert re.search(r"^MemoryDenyWriteExecute=yes$", STREAMER_UNIT.read_text(), re.M)


def test_numba_caches_its_kernels_in_the_units_cache_directory():
    text = UNIT.read_text()
    assert re.search(r"^CacheDirectory=cellctl$", text, re.M)
    assert re.search(r"^Environment=NUMBA_CACHE_DIR=/var/cache/cellctl/\S+$", text, re.M)


HMI_UNIT = REPO / "systemd" / "cellctl-hmi.service"


def test_the_panel_unit_verifies_and_its_exposure_is_quoted_in_the_hmi_doc(tmp_path):
    score = verified_exposure(HMI_UNIT, tmp_path)
    assert f"cellctl-hmi.service: exposure level {score}" in (REPO / "docs" / "hmi.md").read_text()


# The panel's own parts under the kernel's MemoryDenyWriteExecute (prctl PR_SET_MDWE): the
# application, and a PAM conversation (python-pam's ctypes callback, a libffi closure).
HMI_MDWE_SNIPPET = """
import ctypes, sys
libc = ctypes.CDLL(None, use_errno=True)
if libc.prctl(65, 1, 0, 0, 0) != 0:  # PR_SET_MDWE, PR_MDWE_REFUSE_EXEC_GAIN (Linux 6.3+)
    print("no-mdwe"); sys.exit(0)
import pam, uvicorn
from cellctl.hmi.app import create_app
from cellctl.hmi.auth import PamAuthenticator
create_app("/nonexistent/control.sock", PamAuthenticator("login"))
print("refused" if not pam.pam().authenticate("ctltest-no-such-user", "x", service="login") else "accepted")
"""


def test_the_panel_unit_runs_in_the_panels_group_and_keeps_memory_deny_write_execute(tmp_path):
    from cellctl.daemon.access import HMI_GROUP

    text = HMI_UNIT.read_text()
    for line in (f"User={HMI_GROUP}", f"Group={HMI_GROUP}", "ProtectSystem=strict", "NoNewPrivileges=yes",
                 "MemoryDenyWriteExecute=yes", "IPAddressDeny=any", "IPAddressAllow=localhost",
                 "CapabilityBoundingSet=", "Restart=on-failure"):
        assert re.search(rf"^{re.escape(line)}$", text, re.M), line
    assert {"cellctl-view", "shadow"} <= set(re.search(r"^SupplementaryGroups=(.*)$", text, re.M).group(1).split())
    assert not re.search(r"^PrivateUsers=yes$", text, re.M)  # SO_PEERCRED and the group must be the real ones
    # The panel on loopback, on the daemon unit's socket.
    daemon_socket = re.search(r"--socket (\S+)", UNIT.read_text()).group(1)
    assert re.search(rf"^ExecStart=\S+/cellctl hmi --listen 127\.0\.0\.1:\d+ --socket {re.escape(daemon_socket)}$",
                     text, re.M)
    script = tmp_path / "hmi_mdwe.py"
    script.write_text(HMI_MDWE_SNIPPET)
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, cwd=REPO)
    if result.stdout.startswith("no-mdwe"):
        pytest.skip("this kernel has no PR_SET_MDWE (Linux 6.3+)")
    assert result.returncode == 0 and result.stdout.strip() == "refused", result.stdout + result.stderr
