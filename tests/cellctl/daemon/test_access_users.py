"""Access control with real Unix users and groups (root only).

The test creates the groups cellctl-view/-operator/-maint (only those that
do not exist, and removes only those) and four users, starts the real daemon,
and runs the CLI as each user (``as_user.py``: a full setuid in the child).
Every user who may use the API is in cellctl-view, as docs/install.md says,
because the socket file is 0660 group cellctl-view.
"""

from __future__ import annotations

import grp
import json
import os
import pwd
import shutil
import subprocess
import tempfile
from pathlib import Path

import pytest

from tests.cellctl.daemon.conftest import account_exists

from tests.cellctl.daemon.conftest import PYTHON, REPO, Daemon

pytestmark = [
    pytest.mark.root,
    pytest.mark.skipif(os.geteuid() != 0, reason="creating users and groups needs root"),
    pytest.mark.skipif(shutil.which("useradd") is None or shutil.which("groupadd") is None,
                       reason="useradd/groupadd not installed"),
]

AS_USER = Path(__file__).with_name("as_user.py")
GROUP_NAMES = ("cellctl-view", "cellctl-operator", "cellctl-maint")
USERS = {
    "ctltest-view": ["cellctl-view"],
    "ctltest-op": ["cellctl-view", "cellctl-operator"],
    "ctltest-maint": ["cellctl-view", "cellctl-maint"],
    "ctltest-none": [],
}


@pytest.fixture(scope="module")
def users():
    created_groups = []
    for group in GROUP_NAMES:
        if not account_exists(grp.getgrnam, group):
            subprocess.run(["groupadd", group], check=True)
            created_groups.append(group)
    for user, groups in USERS.items():
        if account_exists(pwd.getpwnam, user):  # left over from an interrupted run
            subprocess.run(["userdel", user], check=True)
        command = ["useradd", "-M", "-s", "/usr/sbin/nologin", "-U"]
        if groups:
            command += ["-G", ",".join(groups)]
        subprocess.run([*command, user], check=True)
    try:
        yield USERS
    finally:
        for user in USERS:
            subprocess.run(["userdel", user], check=False)
        for group in created_groups:
            subprocess.run(["groupdel", group], check=False)


@pytest.fixture(scope="module")
def users_daemon(users, tmp_path_factory):
    folder = Path(tempfile.mkdtemp(prefix="cellctl-sock-"))
    folder.chmod(0o755)
    running = Daemon(tmp_path_factory.mktemp("users-daemon"), folder)
    yield running
    running.stop()
    shutil.rmtree(folder, ignore_errors=True)


def run_as(daemon: Daemon, user: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([PYTHON, str(AS_USER), user, str(daemon.socket_path), *args],
                          cwd=REPO, capture_output=True, text=True, timeout=30)


def _ok(result) -> dict:
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def _denied(result, group: str) -> None:
    assert result.returncode == 4, result.stderr
    assert f"needs group {group}" in result.stderr, result.stderr


def test_the_socket_belongs_to_the_view_group(users_daemon):
    info = users_daemon.socket_path.stat()
    assert grp.getgrgid(info.st_gid).gr_name == "cellctl-view"


def test_a_viewer_sees_the_state_and_may_estop_but_not_operate(users_daemon):
    assert _ok(run_as(users_daemon, "ctltest-view", "status", "--json"))["state"] in ("Stopped", "Aborted")
    _denied(run_as(users_daemon, "ctltest-view", "reset"), "cellctl-operator")
    _denied(run_as(users_daemon, "ctltest-view", "mode", "maintenance"), "cellctl-maint")
    _denied(run_as(users_daemon, "ctltest-view", "jog", "joint", "S1", "5"), "cellctl-maint")
    _denied(run_as(users_daemon, "ctltest-view", "io", "--force", "valve_1=1"), "cellctl-maint")
    stopped = _ok(run_as(users_daemon, "ctltest-view", "estop", "--json"))
    assert (stopped["outcome"], stopped["state"]) == ("done", "Aborted")


def test_an_operator_runs_the_machine_but_may_not_jog_or_force(users_daemon):
    _ok(run_as(users_daemon, "ctltest-op", "estop", "--json"))
    assert _ok(run_as(users_daemon, "ctltest-op", "clear", "--json"))["state"] == "Stopped"
    _denied(run_as(users_daemon, "ctltest-op", "mode", "manual"), "cellctl-maint")
    _denied(run_as(users_daemon, "ctltest-op", "home", "--all"), "cellctl-maint")
    _denied(run_as(users_daemon, "ctltest-op", "jog", "cart", "z", "-10", "--frame", "hand"), "cellctl-maint")
    _denied(run_as(users_daemon, "ctltest-op", "io", "--force", "valve_1=1"), "cellctl-maint")
    assert _ok(run_as(users_daemon, "ctltest-op", "reset", "--json"))["state"] == "Idle"


def test_maintenance_may_jog_home_and_force(users_daemon):
    _ok(run_as(users_daemon, "ctltest-maint", "stop", "--json"))
    assert _ok(run_as(users_daemon, "ctltest-maint", "mode", "maintenance", "--json"))["outcome"] == "done"
    _ok(run_as(users_daemon, "ctltest-maint", "home", "--all", "--json"))
    _ok(run_as(users_daemon, "ctltest-maint", "jog", "joint", "S1", "-5", "--json"))
    _ok(run_as(users_daemon, "ctltest-maint", "io", "--force", "valve_1=1", "--json"))
    status = _ok(run_as(users_daemon, "ctltest-maint", "status", "--json"))
    assert status["unit_mode"] == "Maintenance" and status["joints_deg"]["S1"] == -5.0
    assert all(status["homed"].values())
    assert _ok(run_as(users_daemon, "ctltest-maint", "io", "--json"))["outputs"]["valve_1"] is True
    _ok(run_as(users_daemon, "ctltest-maint", "mode", "production", "--json"))


def test_a_user_in_no_group_cannot_connect(users_daemon):
    # The socket file's mode stops them first ...
    blocked = run_as(users_daemon, "ctltest-none", "status")
    assert blocked.returncode == 4 and "permission denied" in blocked.stderr, blocked.stderr
    # ... and with the file opened up, the daemon's peer-credential check refuses them.
    users_daemon.socket_path.chmod(0o666)
    try:
        refused = run_as(users_daemon, "ctltest-none", "estop")
    finally:
        users_daemon.socket_path.chmod(0o660)
    uid = pwd.getpwnam("ctltest-none").pw_uid
    assert refused.returncode == 4
    assert f"access denied: ctltest-none (uid {uid}) is in none of the groups" in refused.stderr, refused.stderr
    assert run_as(users_daemon, "ctltest-view", "status").returncode == 0  # the daemon keeps serving


def test_the_audit_log_names_each_caller(users_daemon):
    entries = [json.loads(line) for line in users_daemon.audit_path.read_text().splitlines()]
    by_user = {e["user"]: e for e in entries}
    for user in USERS:
        assert user in by_user, sorted(by_user)
        assert by_user[user]["uid"] == pwd.getpwnam(user).pw_uid
    denied = [e for e in entries if e["user"] == "ctltest-view" and e["outcome"] == "refused"]
    assert {e["command"]["cmd"] for e in denied} >= {"reset", "jog_joint", "force_output", "mode"}
    assert any(e["user"] == "ctltest-none" and "connect" in e["command"] for e in entries)
