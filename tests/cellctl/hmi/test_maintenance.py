"""The maintenance page against ``cellctl sim up``: homing with its progress, the hold-to-run
jog in a real browser (the arm moves in the plant's truth while the button is held, and
stops when it is let go, when the page is closed and when the network is lost), the
pendant's rules over HTTP (a press that ended is never revived by a late keep-alive), and
a viewer's and an operator's page without controls, whose forged jog the daemon refuses.

Fixtures (``cell``, ``browser``, ``shots``) in conftest.py; the screenshot
docs/img/hmi-maintenance.png with ``CELLCTL_HMI_SCREENSHOTS=docs/img``."""

from __future__ import annotations

import secrets
import time

import numpy as np
import pytest

from cellctl.daemon.client import ControlClient
from cellctl.hmi.maintenance import MAX_KEEPALIVE_GAP_S
from tests.cellctl.hmi.conftest import CHROMIUM, USERS, Browserless, open_page

playwright = pytest.importorskip("playwright.sync_api", reason="playwright (the test extra) is not installed")
pytestmark = [pytest.mark.skipif(not CHROMIUM.exists(), reason="no /usr/bin/chromium (apt-get install chromium)"),
              pytest.mark.slow]

MAINT, OPERATOR, VIEWER = "ctltest-hmi-maint", "ctltest-hmi-op", "ctltest-hmi-view"
#: The plant in real time: the jogs, the deadman and homing as at the cell.
SIM_SPEED = 1
#: Pad travel (mm, plant truth) that counts as "moved", and the wobble that counts as "at rest".
MOVED_MM = 1.0
AT_REST_MM = 0.05
#: How long the arm may take to come to rest after the last keep-alive in these tests (real s):
#: the 200 ms deadman, the jog's deceleration and the truth's poll, on a loaded machine.
STOPS_WITHIN_S = 2.0


def pads(up) -> np.ndarray:
    """Where the plant's suction pads are (mm, world): the arm's truth, not the daemon's."""
    return np.asarray(up.frames("/truth")["pads_mm"], dtype=float)


def wait_moving(up, page, start: np.ndarray, timeout_s: float = 10.0) -> float:
    """Seconds until the pads have moved MOVED_MM from ``start``."""
    began = time.monotonic()
    while np.max(np.abs(pads(up) - start)) < MOVED_MM:
        if time.monotonic() - began > timeout_s:
            status = daemon(up, "status")
            raise AssertionError(f"the arm did not move while the jog button was held: the page says "
                                 f"{page.inner_text('#result')!r}; {status['state']}, drives enabled "
                                 f"{status['drives_enabled']}, jog {status['jog']}")
        time.sleep(0.05)
    return time.monotonic() - began


def wait_at_rest(up, since: float) -> float:
    """Seconds from ``since`` until two truth readings 0.3 s apart agree (the arm at rest)."""
    last = pads(up)
    while True:
        time.sleep(0.3)
        now = pads(up)
        if np.max(np.abs(now - last)) < AT_REST_MM:
            return time.monotonic() - 0.3 - since
        assert time.monotonic() - since < STOPS_WITHIN_S + 5, "the arm never came to rest"
        last = now


def daemon(up, cmd: str) -> dict:
    """The daemon's answer to ``status`` or ``io`` (straight from the socket: no CLI start-up)."""
    with ControlClient(up.up["socket"]) as client:
        return client.call({"cmd": cmd})[cmd]


def jog_state(up) -> dict:
    status = daemon(up, "status")
    return {"motion": status["motion"], **status["jog"]}


def hold_down(page, up, button: str, speed_deg_s: str = "2") -> tuple[np.ndarray, float]:
    """Press and hold ``button`` (a CSS selector) until the plant's arm has moved: the pads where
    they were before, and the seconds that took."""
    if page.locator("#jog-speed").is_visible():
        page.select_option("#jog-speed", speed_deg_s)
    start = pads(up)
    page.hover(button)
    page.mouse.down()
    return start, wait_moving(up, page, start)


def maint_page(browser, panel):
    context, page = open_page(browser, panel, MAINT, path="/maint")
    playwright.expect(page.locator("#connection")).to_have_text("live")
    playwright.expect(page.locator("#joints button.jog")).to_have_count(14)
    return context, page


@pytest.fixture(scope="module")
def maintenance(cell, browser):
    """The cell in Maintenance mode with S2 homed through the page's buttons, each homing step
    shown as the daemon reports it; the drives enabled (homing enables them), which every jog
    needs.

    One joint, not Home all (tens of seconds more): S2 searches its switch and moves to the home
    posture for about 10 s, long enough to see the page follow; the jogs here (S1, not homed:
    within the drive's range) need no more."""
    up, panel = cell
    context, page = maint_page(browser, panel)
    try:
        page.click("#modes button[data-mode=maintenance]")
        playwright.expect(page.locator("#unit-mode")).to_have_text("Maintenance")
        # Every homing step the page shows (status.homing_joints), as it shows it.
        page.evaluate("""() => {
            window.stepsSeen = new Set();
            const cell = document.querySelector('#joint-S2 .homing');
            new MutationObserver(() => window.stepsSeen.add(cell.textContent))
                .observe(cell, {subtree: true, childList: true, characterData: true});
        }""")
        page.click("#joint-S2 button.home")
        playwright.expect(page.locator("#joint-S2 .homing")).to_have_text("at the home posture", timeout=60_000)
        playwright.expect(page.locator("#joint-S2 .homed")).to_have_text("yes")
        steps = page.evaluate("() => [...window.stepsSeen]")
        print("S2 homing steps shown:", steps)
        # Progress, not only the end: the page showed S2 on its way.
        assert {"searching the home switch", "moving to the home posture"} <= set(steps), steps
        status = daemon(up, "status")
        assert status["homed"]["S2"] and status["homing_joints"]["S2"] == "at the home posture", status
        playwright.expect(page.locator("#motion")).to_have_text("idle")
        if not status["drives_enabled"]:
            up.ok("reset")  # the drives, for the jogs
    finally:
        context.close()
    return up, panel


def test_a_viewer_and_an_operator_get_no_controls_and_their_forged_jog_is_refused(cell, browser):
    up, panel = cell
    before, number = pads(up), jog_state(up)["number"]
    for user in (VIEWER, OPERATOR):
        context, page = open_page(browser, panel, user, path="/maint")
        try:
            playwright.expect(page.locator("#joints tr")).to_have_count(7)  # the joints, read-only
            playwright.expect(page.locator("#no-controls")).to_be_visible()
            for control in ("button.jog", "button.home", "button.force", "#home-all", "#modes button"):
                assert page.locator(control).count() == 0, (user, control)
            # A forged keep-alive with the user's own session and CSRF token: the daemon refuses it.
            forged = page.evaluate("""async (hold) => {
                const s = await (await fetch('/api/session')).json();
                const r = await fetch('/api/maint/jog', {method: 'POST', headers: {'Content-Type': 'application/json',
                    'X-CSRF-Token': s.csrf}, body: JSON.stringify({hold, seq: 0, joint: 'S1', speed_deg_s: 5})});
                return {status: r.status, body: await r.json()};
            }""", secrets.token_hex(8))
            assert forged["status"] == 403 and "needs group cellctl-maint" in forged["body"]["error"], forged
            assert f"{user} via hmi" in forged["body"]["error"]
        finally:
            context.close()
    assert jog_state(up)["number"] == number
    assert np.max(np.abs(pads(up) - before)) < AT_REST_MM


def test_holding_the_jog_button_moves_the_arm_and_letting_go_stops_it(maintenance, browser, shots):
    up, panel = maintenance
    context, page = maint_page(browser, panel)
    try:
        start, moved_after_s = hold_down(page, up, "#joint-S1 button.jog[data-direction='1']")
        playwright.expect(page.locator("#motion")).to_contain_text("jogging")
        page.screenshot(path=str(shots / "hmi-maintenance.png"), full_page=True)
        page.mouse.up()
        released = time.monotonic()
        rest_s = wait_at_rest(up, released)
        state = jog_state(up)
        travel = float(np.max(np.abs(pads(up) - start)))
        print(f"moved {MOVED_MM} mm after {moved_after_s:.2f} s held; at rest {rest_s:.2f} s after letting go; "
              f"{travel:.1f} mm in all; {state}")
        # At rest, whichever stop came first: the page's jog_stop, or on this loaded machine now
        # and then the deadman (a keep-alive late) or the servo streamer's (the daemon late).
        assert rest_s < STOPS_WITHIN_S and state["motion"] == "idle" and state["ended"], state
        # The page says how it ended, as the daemon does (its motion error first).
        status = daemon(up, "status")
        playwright.expect(page.locator("#motion-error")).to_contain_text(
            status["motion_error"] or f"last jog: {status['jog']['ended']}")
    finally:
        context.close()


def test_closing_the_page_while_the_button_is_held_stops_the_jog(maintenance, browser):
    up, panel = maintenance
    context, page = maint_page(browser, panel)
    hold_down(page, up, "#joint-S1 button.jog[data-direction='-1']")
    context.close()  # the tab goes while the button is held down
    closed = time.monotonic()
    rest_s = wait_at_rest(up, closed)
    state = jog_state(up)
    print(f"at rest {rest_s:.2f} s after the page was closed; {state}")
    # The page's last jog_stop (pagehide), or had it not gone out the daemon's deadman.
    assert rest_s < STOPS_WITHIN_S and state["motion"] == "idle" and state["ended"], state


def test_losing_the_network_while_the_button_is_held_stops_the_jog_without_a_stop_request(maintenance, browser):
    up, panel = maintenance
    context, page = maint_page(browser, panel)
    try:
        hold_down(page, up, "#joint-S1 button.jog[data-direction='1']")
        context.set_offline(True)  # the button is still held: no keep-alive, and no jog_stop, gets through
        lost = time.monotonic()
        rest_s = wait_at_rest(up, lost)
        state = jog_state(up)
        print(f"at rest {rest_s:.2f} s after the network was lost; {state}")
        assert rest_s < STOPS_WITHIN_S and state["motion"] == "idle", state
        # Nothing asked for the stop: the daemon's deadman ended the jog (or, when the daemon
        # itself fell behind on this loaded machine, the servo streamer's stop before it).
        assert state["ended"] and state["ended"] != "stopped by jog stop", state
        page.mouse.up()
    finally:
        context.close()


def test_a_press_that_ended_is_never_revived_by_a_late_keep_alive(maintenance):
    up, panel = maintenance
    client = Browserless(panel.url)
    csrf = client.login(MAINT, USERS[MAINT][1])[1]["csrf"]

    def keepalive(hold: str, seq: int) -> tuple[int, dict]:
        return client.call("POST", "/api/maint/jog", {"hold": hold, "seq": seq, "joint": "S2", "speed_deg_s": 1},
                           headers={"X-CSRF-Token": csrf})

    def stop(hold: str) -> tuple[int, dict]:
        return client.call("POST", "/api/maint/jog_stop", {"hold": hold}, headers={"X-CSRF-Token": csrf})

    hold = secrets.token_hex(8)
    assert keepalive(hold, 0)[0] == 200
    assert stop(hold)[0] == 200
    number = jog_state(up)["number"]
    status, body = keepalive(hold, 1)  # after the release: refused, the arm stays at rest
    assert status == 409 and "let go and press again" in body["error"], body
    # Released before its first keep-alive arrived: that keep-alive is refused too.
    early = secrets.token_hex(8)
    assert stop(early)[0] == 200
    assert keepalive(early, 0)[0] == 409
    # A press the panel never saw does not start with a late keep-alive.
    status, body = keepalive(secrets.token_hex(8), 5)
    assert status == 409 and "not known" in body["error"], body
    # Keep-alives further apart than the deadman: the press ends (the arm may have stopped).
    gap = secrets.token_hex(8)
    assert keepalive(gap, 0)[0] == 200
    time.sleep(MAX_KEEPALIVE_GAP_S + 0.3)
    status, body = keepalive(gap, 1)
    assert status == 409 and "deadman" in body["error"], body
    stop(gap)
    state = jog_state(up)
    assert state["number"] == number + 1 and state["motion"] == "idle", state  # only the gap press jogged
    # Bad keep-alives: one line each, nothing sent.
    for bad in ({"hold": "x", "seq": 0, "joint": "S1", "speed_deg_s": 1},
                {"hold": gap, "seq": -1, "joint": "S1", "speed_deg_s": 1},
                {"hold": gap, "seq": 0, "joint": "S1", "speed_deg_s": 1e9},
                {"hold": gap, "seq": 0, "axis": "q", "direction": 1}):
        status, body = client.call("POST", "/api/maint/jog", bad, headers={"X-CSRF-Token": csrf})
        assert status == 400 and "\n" not in body["error"], (bad, body)
    # Without the CSRF token: refused by the panel.
    status, _ = client.call("POST", "/api/maint/jog", {"hold": secrets.token_hex(8), "seq": 0, "joint": "S1",
                                                       "speed_deg_s": 1})
    assert status == 403


def test_forcing_an_output_shows_what_the_coupler_has(maintenance, browser):
    up, panel = maintenance
    context, page = maint_page(browser, panel)
    try:
        outputs = daemon(up, "io")["outputs"]
        name = next(n for n in outputs if not outputs[n] and n.startswith("light_"))
        row = page.locator(f"#output-{name}")
        row.locator("button.force", has_text="On").click()
        playwright.expect(row.locator(".value")).to_have_text("on")
        assert daemon(up, "io")["outputs"][name] is True
        row.locator("button.force", has_text="Off").click()
        playwright.expect(row.locator(".value")).to_have_text("off")
        assert daemon(up, "io")["outputs"][name] is False
    finally:
        context.close()
