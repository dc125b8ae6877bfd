"""The panel's overview in a real browser (Debian's headless chromium, driven by
Playwright) against ``cellctl sim up``: what a person sees.  The fixtures (``cell``,
``browser``, ``shots``) are in conftest.py."""

from __future__ import annotations

import pytest

from tests.cellctl.hmi.conftest import CHROMIUM, open_page
from tests.cellctl.hmi.conftest import sim_status as status

playwright = pytest.importorskip("playwright.sync_api", reason="playwright (the test extra) is not installed")
pytestmark = [pytest.mark.skipif(not CHROMIUM.exists(), reason="no /usr/bin/chromium (apt-get install chromium)"),
              pytest.mark.slow]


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
