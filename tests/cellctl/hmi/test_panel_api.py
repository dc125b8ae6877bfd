"""``cellctl hmi`` against the real daemon (dry run), over HTTP as a script or a forger
would send it: the overview without login, PAM logins, CSRF, roles checked by the
daemon for the user on whose behalf the panel acts, the audit records, one poll loop
for any number of event streams, the listening address rules."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import pytest

from cellctl.daemon.client import ControlClient
from cellctl.hmi.auth import FAILURES_BEFORE_LOCK
from tests.cellctl.daemon.conftest import REPO, Daemon
from tests.cellctl.hmi.conftest import USERS, Browserless, Panel


@pytest.fixture(scope="module")
def cell(tmp_path_factory, panel_users):
    folder = tmp_path_factory.mktemp("hmi-daemon")
    sockets = Path(tempfile.mkdtemp(prefix="cellctl-sock-"))  # outside the 0700 pytest folder: users reach it
    sockets.chmod(0o755)
    daemon = Daemon(folder, sockets, extra=("--metrics-port", "0"))
    try:
        panel = Panel(daemon.socket_path, folder / "hmi.log")
    except BaseException:
        daemon.stop()
        raise
    yield daemon, panel
    assert panel.close() == 0  # SIGTERM: a clean end
    daemon.stop()
    shutil.rmtree(sockets, ignore_errors=True)


def audit(daemon: Daemon) -> list[dict]:
    return [json.loads(line) for line in daemon.audit_path.read_text().splitlines() if line.strip()]


def daemon_state(daemon: Daemon) -> str:
    return json.loads(daemon.cli("status", "--json").stdout)["state"]


def wait_state(daemon: Daemon, state: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while daemon_state(daemon) != state:
        assert time.monotonic() < deadline, f"not {state} within {timeout_s} s: {daemon_state(daemon)}"
        time.sleep(0.1)


def logged_in(panel: Panel, user: str) -> tuple[Browserless, str]:
    client = Browserless(panel.url)
    status, body = client.login(user, USERS[user][1])
    assert status == 200, body
    return client, body["csrf"]


def test_the_overview_needs_no_login_and_shows_the_daemons_state(cell):
    daemon, panel = cell
    status, overview = Browserless(panel.url).call("GET", "/api/overview")
    assert status == 200 and overview["connected"]
    assert overview["state"] == daemon_state(daemon)
    assert set(overview["counters"]) >= {"placed", "rejected", "flagged", "per_hour"}
    with urllib.request.urlopen(panel.url + "/") as page:
        html = page.read().decode()
    # Every asset from the panel itself (no CDN), every link to the panel's own pages.
    links = re.findall(r'(?:src|href)="([^"]+)"', html)
    assert links and all(link.startswith("/") and not link.startswith("//") for link in links), links
    assert {"/static/hmi.css", "/static/hmi.js"} <= set(links)


def test_a_wrong_password_is_refused_and_audited(cell):
    daemon, panel = cell
    status, body = Browserless(panel.url).login("ctltest-hmi-op", "not-the-password")
    assert status == 401 and "login failed" in body["error"]
    failed = [e for e in audit(daemon) if e["command"].get("cmd") == "login" and e["outcome"] == "refused"]
    assert failed and failed[-1]["command"]["user"] == "ctltest-hmi-op" and "127.0.0.1" in failed[-1]["reason"]


def test_a_user_in_no_cellctl_group_gets_no_login(cell):
    _, panel = cell
    status, body = Browserless(panel.url).login("ctltest-hmi-none", USERS["ctltest-hmi-none"][1])
    assert status == 403 and "none of the groups" in body["error"]


def test_every_action_needs_a_login_and_the_csrf_token(cell):
    daemon, panel = cell
    before = daemon_state(daemon)
    status, body = Browserless(panel.url).command("reset", None)
    assert status == 401 and "log in" in body["error"]
    client, csrf = logged_in(panel, "ctltest-hmi-op")
    assert client.command("reset", None)[0] == 403
    assert client.command("reset", "forged-" + csrf)[0] == 403
    # A page of another site posting with the user's cookie: refused by its Origin as well.
    status, _ = client.call("POST", "/api/command", {"cmd": "reset"},
                            headers={"X-CSRF-Token": csrf, "Origin": "http://evil.example"})
    assert status == 403
    assert daemon_state(daemon) == before
    assert not [e for e in audit(daemon) if e["command"].get("cmd") == "reset"]


def test_an_operator_acts_through_the_panel_and_the_audit_names_them(cell):
    daemon, panel = cell
    client, csrf = logged_in(panel, "ctltest-hmi-op")
    assert client.call("GET", "/api/session")[1]["level"] == "operator"
    daemon.cli("abort")  # a known start: Aborted → Clear → Stopped → Reset → Idle
    wait_state(daemon, "Aborted")
    for cmd, state in (("clear", "Stopped"), ("reset", "Idle")):
        status, body = client.command(cmd, csrf)
        assert status == 200 and body["serial"] >= 1, body
        wait_state(daemon, state)
    accepted = [e for e in audit(daemon) if e["command"] == {"cmd": "reset"} and e["outcome"] == "accepted"]
    assert accepted[-1]["user"] == "ctltest-hmi-op via hmi"


def test_a_viewer_is_refused_by_the_daemon_itself(cell):
    daemon, panel = cell
    client, csrf = logged_in(panel, "ctltest-hmi-view")
    before = daemon_state(daemon)
    status, body = client.command("start", csrf)  # a valid session and token: the daemon decides
    assert status == 403 and "needs group cellctl-operator" in body["error"]
    assert "ctltest-hmi-view via hmi" in body["error"]
    assert daemon_state(daemon) == before


def test_only_the_panels_group_may_act_on_behalf_of_a_user(cell, panel_users):
    daemon, _ = cell
    # A viewer's own process asks the daemon to start on behalf of the operator (the checkout
    # is under a 0700 folder: import as root, then drop to the viewer for good).
    script = ("import json, os, pwd, sys; from cellctl.daemon.client import ControlClient\n"
              "user = pwd.getpwnam(sys.argv[2])\n"
              "os.setgroups(os.getgrouplist(user.pw_name, user.pw_gid)); os.setgid(user.pw_gid); os.setuid(user.pw_uid)\n"
              "with ControlClient(sys.argv[1]) as c:\n"
              "    print(json.dumps(c.request({'cmd': 'start', 'on_behalf_of': 'ctltest-hmi-op'})))\n")
    result = subprocess.run([sys.executable, "-c", script, str(daemon.socket_path), "ctltest-hmi-view"], cwd=REPO,
                            capture_output=True, text=True, timeout=30)
    assert result.returncode == 0, result.stderr
    reply = json.loads(result.stdout)
    assert reply["code"] == "denied" and "only group cellctl-hmi" in reply["error"]


def _status_requests(daemon: Daemon) -> float:
    with urllib.request.urlopen(daemon.metrics_url(), timeout=10) as reply:
        text = reply.read().decode()
    return sum(float(line.rsplit(" ", 1)[1]) for line in text.splitlines()
               if line.startswith("cellctl_api_requests_total") and 'cmd="status"' in line)


def test_many_event_streams_share_one_poll_loop(cell):
    daemon, panel = cell
    stop = threading.Event()
    received = [0] * 6

    def listen(index: int) -> None:
        with urllib.request.urlopen(panel.url + "/events", timeout=10) as stream:
            while not stop.is_set():
                line = stream.readline()
                if not line:
                    return
                received[index] += line.startswith(b"event: overview")

    def rate(window_s: float = 3.0) -> float:
        first = _status_requests(daemon)
        time.sleep(window_s)
        return (_status_requests(daemon) - first) / window_s

    idle = rate()
    threads = [threading.Thread(target=listen, args=(i,), name=f"test-sse-{i}") for i in range(len(received))]
    for thread in threads:
        thread.start()
    try:
        busy = rate()
    finally:
        stop.set()
        for thread in threads:
            thread.join(15)
    assert all(count >= 2 for count in received), received
    # Six tabs cost the daemon what none does (one loop at its period, ~2 status requests a second).
    assert busy <= idle + 1.0, (idle, busy)


def test_a_request_on_behalf_of_an_unknown_user_is_refused(cell):
    daemon, _ = cell
    with ControlClient(daemon.socket_path) as client:  # root: may act on behalf of a user, if it exists
        reply = client.request({"cmd": "reset", "on_behalf_of": "ctltest-no-such-user"})
    assert reply["code"] == "denied" and "no user 'ctltest-no-such-user'" in reply["error"]


def test_without_a_daemon_the_overview_says_so_and_shows_no_state(tmp_path):
    panel = Panel(tmp_path / "none.sock", tmp_path / "hmi.log", connected=False)
    try:
        status, overview = Browserless(panel.url).call("GET", "/api/overview")
        stream = urllib.request.urlopen(panel.url + "/events", timeout=30)
        assert stream.readline() == b"event: overview\n"
    finally:
        started = time.monotonic()
        # SIGTERM with an event stream open: the stream is ended, the panel exits 0 (not killed).
        assert panel.close() == 0
    with stream:
        assert b"no daemon at" in stream.read()  # the rest of the stream, to its end
    assert time.monotonic() - started < 15
    assert status == 200 and overview["connected"] is False and "state" not in overview
    assert "no daemon at" in overview["error"]


@pytest.mark.parametrize(("listen", "message"), [
    ("0.0.0.0:8080", "not a loopback address"),
    ("127.0.0.1:99999", "the port must be a number"),
    ("8080", "expected HOST:PORT"),
])
def test_a_network_address_without_tls_is_refused(listen, message, tmp_path):
    result = subprocess.run([sys.executable, "-m", "cellctl", "hmi", "--listen", listen,
                             "--socket", str(tmp_path / "none.sock")], cwd=REPO, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2 and message in result.stderr, result.stderr


def test_password_guessing_is_locked_out(cell):
    # Last in this module: the lock holds this panel's logins from 127.0.0.1 for a minute.
    # Failures count per user name and per address (one failed login above came from here too).
    _, panel = cell
    client = Browserless(panel.url)
    codes = [client.login("ctltest-hmi-view", "guess")[0] for _ in range(FAILURES_BEFORE_LOCK + 1)]
    assert codes[0] == 401 and codes[-1] == 429, codes
    status, body = client.login("ctltest-hmi-view", USERS["ctltest-hmi-view"][1])  # even the right one
    assert status == 429 and "too many failed logins" in body["error"]
