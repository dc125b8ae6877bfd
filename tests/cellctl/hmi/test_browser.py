"""The panel in a real browser (Debian's headless chromium, driven by Playwright) against
``cellctl sim up``: what a person sees.  Nothing downloads a browser build: Playwright
is pointed at /usr/bin/chromium (.ci/run installs it).

``CELLCTL_HMI_SCREENSHOTS=docs/img`` writes the screenshots of docs/hmi.md there
(otherwise into the test's temporary folder)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest

from sim_backends.harness.up_session import UpSession
from tests.cellctl.hmi.conftest import REPO, USERS, Panel

CHROMIUM = Path("/usr/bin/chromium")
playwright = pytest.importorskip("playwright.sync_api", reason="playwright (the test extra) is not installed")
pytestmark = [pytest.mark.skipif(not CHROMIUM.exists(), reason="no /usr/bin/chromium (apt-get install chromium)"),
              pytest.mark.slow]
#: The plant's clock: nothing here waits for motion, only for the daemon's state changes.
SPEED = "5"
TIMEOUT_MS = 30_000


@pytest.fixture(scope="module")
def cell(tmp_path_factory, panel_users):
    folder = tmp_path_factory.mktemp("hmi-up")
    up = UpSession(folder / "state", "--speed", SPEED, cwd=REPO, log=folder / "sim-up.stderr")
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
    with playwright.sync_playwright() as pw:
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


def open_page(browser, panel: Panel, user: str | None = None):
    context = browser.new_context(viewport={"width": 1280, "height": 800})
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(panel.url + "/")
    if user is not None:
        page.fill("#login-user", user)
        page.fill("#login-password", USERS[user][1])
        page.click("#login-button")
        playwright.expect(page.locator("#user")).to_have_text(f"{user} ({'operator' if '-op' in user else 'view'})")
    return context, page


def status(up: UpSession) -> dict:
    return json.loads(up.ok("status", "--json"))


def test_the_overview_shows_the_state_that_status_reports_without_login(cell, browser, shots):
    up, panel = cell
    context, page = open_page(browser, panel)
    try:
        state = status(up)["state"]
        playwright.expect(page.locator("#state")).to_have_text(state)
        playwright.expect(page.locator("#connection")).to_have_text("live")
        assert state in page.inner_text("body")
        assert page.locator("#commands button").count() == 0  # no login: no buttons
        assert page.locator("#login").is_visible()
        page.screenshot(path=str(shots / "hmi-overview-nologin.png"))
    finally:
        context.close()


def test_start_changes_the_state_shown_and_a_viewer_can_not(cell, browser, shots):
    up, panel = cell
    operator_context, operator = open_page(browser, panel, "ctltest-hmi-op")
    viewer_context, viewer = open_page(browser, panel, "ctltest-hmi-view")
    try:
        state = operator.locator("#state")
        if status(up)["state"] != "Idle":
            operator.click("#commands button[data-cmd=reset]")
        playwright.expect(state).to_have_text("Idle")
        assert status(up)["state"] == "Idle"
        playwright.expect(operator.locator("#commands button[data-cmd=start]")).to_be_visible()
        # The viewer sees the same state and no button at all (Start is valid now, not for a viewer).
        playwright.expect(viewer.locator("#state")).to_have_text("Idle")
        assert viewer.locator("#commands button").count() == 0
        # A forged POST from the viewer's page, with the viewer's own session and CSRF token:
        # the daemon checks the viewer's groups and refuses.
        forged = viewer.evaluate("""async () => {
            const s = await (await fetch('/api/session')).json();
            const r = await fetch('/api/command', {method: 'POST', headers: {'Content-Type': 'application/json',
                                  'X-CSRF-Token': s.csrf}, body: JSON.stringify({cmd: 'start'})});
            return {status: r.status, body: await r.json()};
        }""")
        assert forged["status"] == 403 and "needs group cellctl-operator" in forged["body"]["error"], forged
        assert status(up)["state"] == "Idle"
        # The operator clicks Start: the state shown changes, to what the daemon reports.
        operator.click("#commands button[data-cmd=start]")
        playwright.expect(state).not_to_have_text("Idle")
        playwright.expect(state).to_have_text("Execute")
        assert status(up)["state"] == "Execute"
        playwright.expect(viewer.locator("#state")).to_have_text("Execute")
        playwright.expect(operator.locator("#commands button[data-cmd=stop]")).to_be_visible()
        operator.screenshot(path=str(shots / "hmi-overview.png"))
    finally:
        operator_context.close()
        viewer_context.close()
