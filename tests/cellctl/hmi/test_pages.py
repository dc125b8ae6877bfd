"""The current item, items and events pages in a real browser (Debian's headless chromium,
driven by Playwright) against ``cellctl sim up`` (one cell for the module, from the panel
tests' conftest): what a person sees, compared with what the daemon and the plant say.

The module's story: an operator logs in and starts the cell from the overview (the events
page then names them), one item is fed and picked (the current item page shows its
pictures and pose), and the items page lists the ledger and downloads its packing list."""

from __future__ import annotations

import csv
import io
import json
import time
import urllib.request
from pathlib import Path

import pytest

from cellctl.daemon.client import ControlClient
from tests.cellctl.hmi.conftest import TIMEOUT_MS, USERS, Browserless, open_page

pytestmark = pytest.mark.slow
OPERATOR = "ctltest-hmi-op"
#: Real seconds one item may take from the feed to its box (speed 5 on a loaded 2-core machine).
ITEM_S = 240.0


def ask(up, request: dict) -> dict:
    """The daemon's answer on its control socket (what ``cellctl`` asks; no process per call)."""
    with ControlClient(up.up["socket"]) as client:
        return client.call(request)


def ledger_items(up) -> list[dict]:
    """The daemon's ledger: its ``items`` request, as ``cellctl items --json`` lists it."""
    return ask(up, {"cmd": "items", "limit": 1000})["items"]


def status(up) -> dict:
    return ask(up, {"cmd": "status"})["status"]


def plant(up, path: str, body: dict | None = None):
    """The plant's frame server: ``GET /truth``, or a POST (``/safety``)."""
    request = urllib.request.Request(up.up["cameras"] + path, data=None if body is None else json.dumps(body).encode(),
                                     headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=15) as reply:
        return json.loads(reply.read())


def plant_items(up) -> list[dict]:
    return plant(up, "/truth")["items"]


def wait_for(what: str, check, timeout_s: float, every_s: float = 0.5):
    deadline = time.monotonic() + timeout_s
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what}")
        time.sleep(every_s)


def still_running(up) -> None:
    """Fail at once, with the daemon's reasons, when the cell stopped by itself meanwhile."""
    now = status(up)
    if now["state"] not in ("Execute", "Starting"):
        raise AssertionError(f"the cell is {now['state']}: {now.get('acting_error') or ''} "
                             f"{(now.get('cycle') or {}).get('last_error') or ''} {now.get('attention')}")


@pytest.fixture(scope="module", autouse=True)
def patient_expect():
    """What a page shows follows the daemon's state by a poll or two, on a loaded machine."""
    playwright = pytest.importorskip("playwright.sync_api", reason="playwright (the test extra) is not installed")
    playwright.expect.set_options(timeout=TIMEOUT_MS)
    yield
    playwright.expect.set_options(timeout=5_000)  # Playwright's default


@pytest.fixture(scope="module")
def started(cell, browser):
    """The operator's browser, logged in, after Reset and Start on the overview."""
    from playwright.sync_api import expect

    up, panel = cell
    context, page = open_page(browser, panel, OPERATOR)
    state = page.locator("#state")
    if status(up)["state"] != "Idle":
        page.click("#commands button[data-cmd=reset]")
    expect(state).to_have_text("Idle")
    page.click("#commands button[data-cmd=start]")
    expect(state).to_have_text("Execute")
    yield page
    context.close()


@pytest.fixture(scope="module")
def fed(cell, started):
    """One item on the belt of the running cell (``cellctl sim feed``)."""
    up, _ = cell
    up.ok("sim", "feed", "--state-dir", str(up.state_dir), "--items", "1", timeout_s=120)
    return up


def test_the_events_page_names_the_user_who_started_the_cell(cell, browser, started, shots):
    from playwright.sync_api import expect

    up, panel = cell
    page = started
    page.goto(panel.url + "/event-log")
    rows = page.locator("#events-table tbody tr")
    start = rows.filter(has_text="Idle → Starting")
    expect(start.first).to_be_visible()
    cells = start.first.locator("td")
    assert cells.nth(1).inner_text() == "state"
    assert cells.nth(3).inner_text() == "Start"
    assert cells.nth(4).inner_text() == f"{OPERATOR} via hmi"
    # The daemon's own record of it: the audit log names the same user for that Start.
    audit = [json.loads(line) for line in (Path(up.up["socket"]).parent / "audit.jsonl").read_text().splitlines()]
    assert any(e["command"].get("cmd") == "start" and e["outcome"] == "accepted" and e["user"] == f"{OPERATOR} via hmi"
               for e in audit)
    # What the cell did by itself is the cell's, not the operator's.
    execute = rows.filter(has_text="Starting → Execute").first.locator("td")
    assert execute.nth(4).inner_text() == "the cell"
    # Without a login the page names nobody.
    anonymous = browser.new_context()
    try:
        other = anonymous.new_page()
        other.goto(panel.url + "/event-log")
        expect(other.locator("#events-note")).to_contain_text("log in")
        assert other.locator("#events-table tbody tr").count() == 0
    finally:
        anonymous.close()
    page.screenshot(path=str(shots / "hmi-events.png"), full_page=True)


def test_the_current_item_page_shows_the_overlay_of_the_item_being_picked(cell, browser, fed, shots):
    from playwright.sync_api import expect

    up, panel = cell
    context, page = open_page(browser, panel, path="/item")
    try:
        overlay = page.locator("#overlay-img")
        def picture_shown():
            still_running(up)
            return overlay.get_attribute("data-item")

        wait_for("the hand pair's picture", picture_shown, ITEM_S)
        expect(overlay).to_be_visible()
        shown = page.locator("#item-id").inner_text()
        assert overlay.get_attribute("data-item") == shown
        # The daemon works on that very item now (or has just finished it: nothing newer).
        working_on = (status(up).get("cycle") or {}).get("item")
        assert working_on in (shown, None), (working_on, shown)
        assert page.locator("#entry-img").get_attribute("data-item") == shown
        # Once it is in its box: the page shows its last recognition, the one the ledger holds.
        records = wait_for("the item placed or rejected",
                           lambda: [r for r in ledger_items(up) if r["state"] in ("placed", "rejected")], ITEM_S)
        record = next(r for r in records if r["item_id"] == shown)
        assert record["state"] == "placed" and record["found"] is True
        expect(page.locator("#item-state")).to_have_text("placed")
        p = record["pose"]
        drawn = f"x_mm={p['x_mm']:.2f} y_mm={p['y_mm']:.2f} z_mm={p['z_mm']:.2f} theta_deg={p['theta_deg']:.2f}"
        expect(page.locator("#overlay-pose")).to_have_text(drawn)
        expect(page.locator("#pose")).to_have_text(
            f"{p['x_mm']:.1f}, {p['y_mm']:.1f}, {p['z_mm']:.1f} / {p['theta_deg']:.1f}")
        expect(page.locator("#found")).to_have_text("yes")
        # The plant's truth: the one item fed is the one the cell put into a box.
        truth = plant_items(up)
        assert [i["state"] for i in truth] == ["in_box"], truth
        assert "held" in truth[0]["history"]
        # Both pictures are real images: the hand pair is two camera images side by side.
        natural = overlay.evaluate("img => [img.naturalWidth, img.naturalHeight]")
        entry = page.locator("#entry-img").evaluate("img => [img.naturalWidth, img.naturalHeight]")
        assert natural[0] > natural[1] > 0 and entry[0] > 0 and entry[1] > 0, (natural, entry)
        page.screenshot(path=str(shots / "hmi-item.png"), full_page=True)
    finally:
        context.close()


def test_the_items_page_lists_the_ledger_and_downloads_its_packing_list(cell, browser, fed, shots):
    from playwright.sync_api import expect

    up, panel = cell
    records = wait_for("an item placed", lambda: [r for r in ledger_items(up) if r["state"] == "placed"], ITEM_S)
    context, page = open_page(browser, panel, path="/items")
    try:
        rows = page.locator("#items-table tbody tr")
        ledger = ledger_items(up)
        expect(rows).to_have_count(len(ledger))
        shown = rows.evaluate_all("rows => rows.map(r => r.dataset.item)")
        assert sorted(shown) == sorted(r["item_id"] for r in ledger)
        # The packing list as a person downloads it, against the daemon's ledger.
        box_set = status(up)["cycle"]["boxes"]["box_set"]
        expect(page.locator("#box-set")).to_have_text(str(box_set))
        with page.expect_download() as download:
            page.click("#packing-csv")
        listed = list(csv.DictReader(io.StringIO(download.value.path().read_text())))
        expected = sorted((r["box"], r["item_id"]) for r in ledger
                          if r["state"] == "placed" and r["box_set"] == box_set)
        assert [(r["box"], r["item_id"]) for r in listed] == expected and expected, (listed, expected)
        assert {r["confirmed"] for r in listed} == {"yes"} and {r["box_set"] for r in listed} == {str(box_set)}
        with page.expect_download() as download:
            page.click("#packing-json")
        as_json = json.loads(download.value.path().read_text())
        assert [(r["box"], r["item_id"]) for r in as_json["items"]] == expected
        # An item's history: from its arrival to its box.
        page.click(f"#items-table tbody tr[data-item='{records[0]['item_id']}']")
        history = page.locator("#history-events tbody tr")
        expect(history.last).to_contain_text("placed")
        assert history.first.locator("td").nth(2).inner_text() == "arrived"
        expect(page.locator("#resolve")).to_be_hidden()  # a placed item is not for resolving
        # The filters: flagged only shows none of these, the text filter finds the item by its box.
        page.check("#filter-flagged")
        expect(rows).to_have_count(0)
        page.uncheck("#filter-flagged")
        page.fill("#filter-text", records[0]["box"])
        expect(rows.first).to_have_attribute("data-item", records[0]["item_id"])
        page.fill("#filter-text", "")
        page.screenshot(path=str(shots / "hmi-items.png"), full_page=True)
    finally:
        context.close()
    # Resolving goes to the daemon on behalf of the user: a placed item is not the operator's to
    # resolve (the daemon refuses), a viewer may not, and nobody without the session's CSRF token.
    item = records[0]["item_id"]
    operator, viewer = Browserless(panel.url), Browserless(panel.url)
    csrf = operator.login(OPERATOR, USERS[OPERATOR][1])[1]["csrf"]
    view_csrf = viewer.login("ctltest-hmi-view", USERS["ctltest-hmi-view"][1])[1]["csrf"]
    body = {"item": item, "outcome": "rejected", "note": "checked by hand"}
    code, reply = operator.call("POST", "/api/resolve", body, headers={"X-CSRF-Token": csrf})
    assert code == 409 and "placed -> rejected refused" in reply["error"], reply
    assert operator.call("POST", "/api/resolve", body)[0] == 403
    code, reply = viewer.call("POST", "/api/resolve", body, headers={"X-CSRF-Token": view_csrf})
    assert code == 403 and "needs group cellctl-operator" in reply["error"], reply
    assert next(r for r in ledger_items(up) if r["item_id"] == item)["state"] == "placed"


def test_an_item_flagged_by_an_estop_is_resolved_on_the_items_page(cell, browser, fed, shots):
    """E-stop while the cell picks an item: the item needs attention (its whereabouts are not
    known); the operator resolves it on the items page, and the events page has both."""
    from playwright.sync_api import expect

    up, panel = cell
    wait_for("the first item finished", lambda: any(r["state"] == "placed" for r in ledger_items(up)), ITEM_S)
    up.ok("sim", "feed", "--state-dir", str(up.state_dir), "--items", "1", timeout_s=120)
    def picking():
        still_running(up)
        return (status(up).get("cycle") or {}).get("step") in ("pick", "place")

    wait_for("the pick step", picking, ITEM_S, 0.05)
    plant(up, "/safety", {"estop_healthy": False})
    flagged = wait_for("the item flagged", lambda: [r for r in ledger_items(up) if r["state"] == "needs_attention"], 30)
    item = flagged[0]["item_id"]
    context, page = open_page(browser, panel, OPERATOR, path="/items")
    try:
        page.check("#filter-flagged")
        rows = page.locator("#items-table tbody tr")
        expect(rows).to_have_count(1)
        rows.first.click()
        expect(page.locator("#history-attention")).to_contain_text(flagged[0]["attention"]["reason"])
        page.select_option("#resolve-outcome", "rejected")
        page.fill("#resolve-note", "taken out of the pads by hand")
        page.click("#resolve-button")
        expect(page.locator("#resolve-result")).to_contain_text("resolved (serial")
        record = next(r for r in ledger_items(up) if r["item_id"] == item)
        assert record["state"] == "rejected" and record["reject_reason"] == "operator: taken out of the pads by hand"
        expect(rows).to_have_count(0)  # flagged only: none left
        # The events page: the E-stop as the cell's alarm, the resolve as the operator's command.
        page.goto(panel.url + "/event-log")
        events = page.locator("#events-table tbody tr")
        expect(events.filter(has_text=f"resolve_item {item} rejected accepted").first).to_contain_text(
            f"{OPERATOR} via hmi")
        # The interlocks or the cycle (whichever met the open chain first) aborted the cell.
        alarm = page.locator("#events-table tbody tr[data-kind=alarm]").filter(has_text="→ Aborting").first
        expect(alarm).to_contain_text("the cell (")
        # Resolved: the item is no longer among the alarms (those list the items flagged now).
        assert page.locator("#events-table tbody tr[data-kind=alarm]").filter(has_text=item).count() == 0
    finally:
        context.close()
