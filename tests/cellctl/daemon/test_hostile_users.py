"""What a hostile local user can do to the control API (root only: real users).

A member of cellctl-view may connect, read and stop; the tests here check
that this is all it can do: holding every connection it is allowed does not
delay an operator's E-stop, and a socket it serves itself receives no
operator's command.  Users and groups come from test_access_users' fixture.
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import tempfile
from pathlib import Path

import pytest

from tests.cellctl.daemon.conftest import PYTHON, REPO, Daemon
from tests.cellctl.daemon.test_access_users import AS_USER, users  # noqa: F401  (module fixture)

pytestmark = [
    pytest.mark.root,
    pytest.mark.skipif(os.geteuid() != 0, reason="creating users and groups needs root"),
    pytest.mark.skipif(shutil.which("useradd") is None or shutil.which("groupadd") is None,
                       reason="useradd/groupadd not installed"),
]

PEER = Path(__file__).with_name("peer.py")
# The functional bound of the issue: a stop is not held up by other callers.
ESTOP_BOUND_S = 0.100


@pytest.fixture(scope="module")
def hostile_daemon(users, tmp_path_factory):  # noqa: F811
    folder = Path(tempfile.mkdtemp(prefix="cellctl-sock-"))
    folder.chmod(0o755)
    running = Daemon(tmp_path_factory.mktemp("hostile-daemon"), folder)
    yield running
    running.stop()
    shutil.rmtree(folder, ignore_errors=True)


def _peer(*args: str) -> subprocess.Popen:
    return subprocess.Popen([PYTHON, str(PEER), *args], cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _as_user(user: str, socket: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([PYTHON, str(AS_USER), user, socket, *args], cwd=REPO, capture_output=True, text=True,
                          timeout=60)


def test_a_viewer_holding_every_connection_it_can_does_not_delay_an_operators_estop(hostile_daemon):
    control = str(hostile_daemon.socket_path)
    stop = str(hostile_daemon.socket_path.with_name("control-stop.sock"))  # the documented stop socket
    holder = _peer("hold", "ctltest-view", control, stop)
    try:
        held = json.loads(holder.stdout.readline() or "{}")
        assert held, holder.stderr.read() if holder.poll() is not None else "no report from the holder"
        # The viewer got some connections, and then a refusal of its own (a cap, not the daemon's end).
        assert held["held"][control] >= 1
        assert "too many connections from ctltest-view" in held["refusals"][control], held
        timings = []
        for _ in range(5):
            run = subprocess.run([PYTHON, str(PEER), "estop", "ctltest-op", control, stop], cwd=REPO,
                                 capture_output=True, text=True, timeout=30)
            report = json.loads(run.stdout)
            assert report["reply"].get("ok"), report
            timings.append(report["seconds"])
        assert statistics.median(timings) < ESTOP_BOUND_S, timings
        assert max(timings) < 10 * ESTOP_BOUND_S, timings
        # The CLI's E-stop and status work for the operator meanwhile.
        cli = _as_user("ctltest-op", control, "estop", "--json")
        assert cli.returncode == 0, cli.stderr
        assert json.loads(cli.stdout.splitlines()[-1])["outcome"] == "done"
        status = _as_user("ctltest-op", control, "status", "--json")
        assert status.returncode == 0 and json.loads(status.stdout)["state"] == "Aborted", status.stderr
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
        holder.stdout.close()
        holder.stderr.close()


def test_an_operators_estop_to_a_socket_a_viewer_serves_is_not_sent(users, tmp_path):  # noqa: F811
    folder = Path(tempfile.mkdtemp(prefix="cellctl-impostor-"))
    try:
        folder.chmod(0o755)
        view = __import__("pwd").getpwnam("ctltest-view")
        os.chown(folder, view.pw_uid, view.pw_gid)
        fake = folder / "control.sock"
        impostor = _peer("serve", "ctltest-view", str(fake))
        try:
            assert impostor.stdout.readline().strip() == "listening", impostor.stderr.read()
            result = _as_user("ctltest-op", str(fake), "estop", "--json")
        finally:
            impostor.stdin.close()
            impostor.wait(timeout=30)
            impostor.stdout.close()
            impostor.stderr.close()
        assert result.returncode != 0
        assert "served by ctltest-view" in result.stderr and "not by the cellctl daemon" in result.stderr, result.stderr
        assert "done" not in result.stdout and "accepted" not in result.stdout
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def test_the_daemon_refuses_a_socket_directory_a_viewer_owns(users, tmp_path):  # noqa: F811
    folder = Path(tempfile.mkdtemp(prefix="cellctl-theirs-"))
    try:
        view = __import__("pwd").getpwnam("ctltest-view")
        os.chown(folder, view.pw_uid, view.pw_gid)
        result = subprocess.run(
            [PYTHON, "-m", "cellctl", "daemon", "--dry-run", "--config", str(REPO / "config" / "cell.sim.yaml"),
             "--socket", str(folder / "control.sock"), "--audit", str(tmp_path / "audit.jsonl"),
             "--ledger", str(tmp_path / "ledger.sqlite")],
            cwd=REPO, capture_output=True, text=True, timeout=60)
        assert result.returncode == 2, result.stdout[-2000:] + result.stderr
        assert f"socket directory {folder}: owned by ctltest-view" in result.stdout + result.stderr
        assert not (folder / "control.sock").exists()
    finally:
        shutil.rmtree(folder, ignore_errors=True)
