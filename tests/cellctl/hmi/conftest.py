"""Fixtures of the panel's tests: the cell PC's test users (real accounts with a
password, checked by PAM; root only), ``cellctl hmi`` in its own process, and for the
browser tests ``cellctl sim up`` with a panel on it (``cell``, one per module), headless
Debian chromium driven by Playwright (``browser``), and where screenshots go (``shots``).

Nothing downloads a browser build: Playwright is pointed at /usr/bin/chromium (.ci/run
installs it).  ``CELLCTL_HMI_SCREENSHOTS=docs/img`` writes the screenshots of
docs/hmi.md there (otherwise into the test's temporary folder)."""

from __future__ import annotations

import grp
import http.cookiejar
import json
import os
import pwd
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

from tests.cellctl.daemon.conftest import account_exists

REPO = Path(__file__).resolve().parents[3]
GROUP_NAMES = ("cellctl-view", "cellctl-operator", "cellctl-maint")
#: user → (groups, password); the password is set with chpasswd and checked through PAM.
USERS = {
    "ctltest-hmi-maint": (("cellctl-view", "cellctl-operator", "cellctl-maint"), "maint-Passw0rd"),
    "ctltest-hmi-op": (("cellctl-view", "cellctl-operator"), "op-Passw0rd"),
    "ctltest-hmi-view": (("cellctl-view",), "view-Passw0rd"),
    "ctltest-hmi-none": ((), "none-Passw0rd"),
}
PANEL_START_S = 60.0
CHROMIUM = Path("/usr/bin/chromium")
#: The plant's clock in the browser tests (``sim up --speed``).
SIM_SPEED = "5"
TIMEOUT_MS = 30_000


def level_of(user: str) -> str:
    """The level the groups of ``user`` (:data:`USERS`) give, as the panel names it."""
    groups = USERS[user][0]
    return next((level for level in ("maint", "operator", "view") if f"cellctl-{level}" in groups), "none")


@pytest.fixture(scope="module")
def panel_users():
    """The users of :data:`USERS` (and the cellctl groups that were missing, removed after the
    module: other tests check what the daemon does when a group does not exist)."""
    if os.geteuid() != 0 or not all(shutil.which(t) for t in ("useradd", "groupadd", "chpasswd")):
        pytest.skip("real users with passwords (PAM) need root and useradd/groupadd/chpasswd")
    created = []
    for group in GROUP_NAMES:
        if not account_exists(grp.getgrnam, group):
            subprocess.run(["groupadd", group], check=True)
            created.append(group)
    for user, (groups, password) in USERS.items():
        if account_exists(pwd.getpwnam, user):  # left over from an interrupted run
            subprocess.run(["userdel", user], check=True)
        subprocess.run(["useradd", "-M", "-s", "/usr/sbin/nologin", "-U", *(["-G", ",".join(groups)] if groups else []),
                        user], check=True)
        subprocess.run(["chpasswd"], input=f"{user}:{password}\n", text=True, check=True)
    try:
        yield USERS
    finally:
        for user in USERS:
            subprocess.run(["userdel", user], check=False)
        for group in created:
            subprocess.run(["groupdel", group], check=False)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


class Panel:
    """``cellctl hmi`` on a free loopback port, for the daemon at ``socket_path``; up when its
    overview answers (``connected``: and shows the daemon connected)."""

    def __init__(self, socket_path: Path, log: Path, *, connected: bool = True) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log = open(log, "wb")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "cellctl", "hmi", "--listen", f"127.0.0.1:{self.port}", "--socket", str(socket_path)],
            cwd=REPO, stdout=self.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        deadline = time.monotonic() + PANEL_START_S
        while True:
            try:
                with urllib.request.urlopen(self.url + "/api/overview", timeout=5) as reply:
                    if json.loads(reply.read()).get("connected") or not connected:
                        break
            except OSError:
                pass
            if self.process.poll() is not None or time.monotonic() > deadline:
                self.close()
                raise AssertionError(f"cellctl hmi did not come up; see {log}")
            time.sleep(0.2)

    def close(self) -> int:
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGTERM)
            try:
                self.process.wait(20)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(5)
        self.log.close()
        return self.process.returncode


class Browserless:
    """An HTTP client with a cookie jar: what a script (or a forger) can send to the panel."""

    def __init__(self, url: str) -> None:
        self.url = url
        self.opener = urllib.request.build_opener(urllib.request.HTTPCookieProcessor(http.cookiejar.CookieJar()))

    def call(self, method: str, path: str, body: dict | None = None, headers: dict | None = None) -> tuple[int, dict]:
        request = urllib.request.Request(self.url + path, method=method, headers={"Content-Type": "application/json",
                                                                                  **(headers or {})},
                                         data=None if body is None else json.dumps(body).encode())
        try:
            with self.opener.open(request, timeout=30) as reply:
                return reply.status, json.loads(reply.read())
        except urllib.error.HTTPError as err:
            with err:
                return err.code, json.loads(err.read() or b"{}")

    def login(self, user: str, password: str) -> tuple[int, dict]:
        return self.call("POST", "/api/login", {"user": user, "password": password})

    def command(self, cmd: str, csrf: str | None) -> tuple[int, dict]:
        return self.call("POST", "/api/command", {"cmd": cmd}, headers={"X-CSRF-Token": csrf} if csrf else {})


# -- the browser tests --------------------------------------------------------------


@pytest.fixture(scope="module")
def cell(request, tmp_path_factory, panel_users):
    """``cellctl sim up`` and a panel on its socket, for one test module (at the module's
    ``SIM_SPEED`` when it has one)."""
    from sim_backends.harness.up_session import UpSession

    folder = tmp_path_factory.mktemp("hmi-up")
    speed = str(getattr(request.module, "SIM_SPEED", SIM_SPEED))
    up = UpSession(folder / "state", "--speed", speed, cwd=REPO, log=folder / "sim-up.stderr")
    try:
        panel = Panel(Path(up.up["socket"]), folder / "hmi.log")
    except BaseException:
        up.close()
        raise
    yield up, panel
    panel.close()
    up.close()


@pytest.fixture(scope="module")
def browser():
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright (the test extra) is not installed")
    if not CHROMIUM.exists():
        pytest.skip("no /usr/bin/chromium (apt-get install chromium)")
    with sync_api.sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=str(CHROMIUM), headless=True,
                                      args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"])
        yield chromium
        chromium.close()


@pytest.fixture
def shots(tmp_path) -> Path:
    folder = Path(os.environ.get("CELLCTL_HMI_SCREENSHOTS") or tmp_path)
    folder = folder if folder.is_absolute() else REPO / folder
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def open_page(browser, panel: Panel, user: str | None = None, path: str = "/"):
    """A new browser context on the panel's page ``path``, logged in as ``user`` first (on the
    overview's login form)."""
    from playwright.sync_api import expect

    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(panel.url + "/")
    if user is not None:
        page.fill("#login-user", user)
        page.fill("#login-password", USERS[user][1])
        page.click("#login-button")
        expect(page.locator("#user")).to_have_text(f"{user} ({level_of(user)})")
    if path != "/":
        page.goto(panel.url + path)
    return context, page


def sim_status(up) -> dict:
    """``cellctl status --json`` of the simulated cell."""
    return json.loads(up.ok("status", "--json"))
