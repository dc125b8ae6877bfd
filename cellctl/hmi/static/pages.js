// The item, items and events pages.  Live: ONE EventSource on /events (the hub's overviews,
// the same stream as the overview page); a page asks the panel for more only when what the
// overview says changed (the item, its step, the counters, the state).  Logging in happens on
// the overview; the session cookie covers every page.
"use strict";
const LEVELS = { none: 0, view: 1, operator: 2, maint: 3 };
const $ = (id) => document.getElementById(id);
const show = (id, value) => { $(id).textContent = value === null || value === undefined || value === "" ? "–" : String(value); };
let session = { user: null, level: "none" };

function when(stamp) {  // ISO 8601 (UTC) → "YYYY-MM-DD HH:MM:SS"
  return stamp ? String(stamp).slice(0, 19).replace("T", " ") : "";
}

function cell(text) { const td = document.createElement("td"); td.textContent = text === null || text === undefined ? "" : String(text); return td; }

function row(values, attrs = {}) {
  const tr = document.createElement("tr");
  tr.append(...values.map(cell));
  for (const [k, v] of Object.entries(attrs)) tr.dataset[k] = v;
  return tr;
}

function pose(p) {
  return p ? `${p.x_mm.toFixed(1)}, ${p.y_mm.toFixed(1)}, ${p.z_mm.toFixed(1)} / ${p.theta_deg.toFixed(1)}` : "";
}

async function getJson(url) {
  const reply = await fetch(url, { credentials: "same-origin" });
  const body = await reply.json().catch(() => ({}));
  return { ok: reply.ok, status: reply.status, body };
}

async function loadSession() {
  session = (await getJson("/api/session")).body;
  $("user").textContent = session.user ? `${session.user} (${session.level})` : "not logged in: log in on the overview";
}

function live(onView) {
  const stream = new EventSource("/events");
  stream.addEventListener("overview", (event) => {
    const view = JSON.parse(event.data);
    const conn = $("connection");
    conn.textContent = view.connected ? "live" : `no daemon: ${view.error || "?"}`;
    conn.classList.toggle("lost", !view.connected);
    onView(view);
  });
  stream.onerror = () => { $("connection").textContent = "panel unreachable: reconnecting…"; $("connection").classList.add("lost"); };
}

// -- current item ---------------------------------------------------------------

async function loadPicture(img, note, url) {
  const reply = await fetch(url, { credentials: "same-origin" });
  if (!reply.ok) {
    const body = await reply.json().catch(() => ({}));
    img.hidden = true;
    note.textContent = body.error || reply.statusText;
    return null;
  }
  const blob = await reply.blob();
  if (img.src) URL.revokeObjectURL(img.src);
  img.src = URL.createObjectURL(blob);
  img.dataset.item = reply.headers.get("X-Item") || "";
  img.hidden = false;
  note.textContent = "";
  return reply.headers.get("X-Pose") || "";
}

function itemPage() {
  let asked = null, shown = { entry: null, overlay: null };
  async function refresh(view) {
    const answer = (await getJson("/api/current")).body;
    const item = answer.item;
    $("item-label").textContent = answer.working_on ? "Working on" : "Newest item (the cycle works on none now)";
    if (!item) { show("item-id", "none"); return; }
    show("item-id", item.item_id); show("item-state", item.state);
    show("pose", pose(item.pose)); show("fitness", item.fitness === null ? "" : item.fitness.toFixed(3));
    show("found", item.found === null ? "" : item.found ? "yes" : "NO");
    const id = encodeURIComponent(item.item_id);
    const entryKey = `${item.item_id}|${item.model_sha256}`;
    if (item.model_sha256 && shown.entry !== entryKey) {
      shown.entry = entryKey;
      await loadPicture($("entry-img"), $("entry-note"), `/api/picture/${id}/entry?v=${encodeURIComponent(item.model_sha256)}`);
    } else if (!item.model_sha256) { $("entry-img").hidden = true; $("entry-note").textContent = "no model photo yet"; }
    const overlayKey = `${item.item_id}|${item.recognized_at}`;
    if (item.recognized_at && shown.overlay !== overlayKey) {
      shown.overlay = overlayKey;
      const drawn = await loadPicture($("overlay-img"), $("overlay-note"), `/api/picture/${id}/overlay?v=${encodeURIComponent(item.recognized_at)}`);
      show("overlay-pose", drawn);
    } else if (!item.recognized_at) {
      $("overlay-img").hidden = true; show("overlay-pose", ""); $("overlay-note").textContent = "not recognised yet";
    }
  }
  live((view) => {
    show("cycle-step", view.step); show("cycle-state", view.state);
    const c = view.counters || {};
    const key = [view.item, view.step, c.of_items, c.placed, c.rejected, c.flagged].join("|");
    if (key !== asked) { asked = key; refresh(view); }
  });
}

// -- items and boxes --------------------------------------------------------------

function itemsPage() {
  let asked = null, selected = null;
  async function list() {
    const q = new URLSearchParams();
    if ($("filter-state").value) q.set("state", $("filter-state").value);
    if ($("filter-flagged").checked) q.set("flagged", "1");
    if ($("filter-text").value.trim()) q.set("q", $("filter-text").value.trim());
    const answer = (await getJson(`/api/items?${q}`)).body;
    const select = $("filter-state");
    if (select.options.length === 1) {
      for (const s of answer.states || []) { const o = document.createElement("option"); o.value = s; o.textContent = s; select.append(o); }
    }
    const rows = (answer.items || []).map((i) => {
      const note = i.state === "needs_attention" ? (i.attention || {}).reason : i.state === "rejected" ? i.reject_reason : "";
      const tr = row([i.item_id, i.state, i.box ? `${i.box} (set ${i.box_set})` : "", pose(i.pose),
                      i.fitness === null ? "" : i.fitness.toFixed(3), when(i.arrived_at), note || ""],
                     { item: i.item_id, state: i.state });
      tr.addEventListener("click", () => history(i.item_id));
      return tr;
    });
    $("items-table").tBodies[0].replaceChildren(...rows);
    $("items-count").textContent = answer.connected ? `${rows.length} shown of ${answer.of} in the ledger` : "no daemon";
    show("box-set", answer.box_set);
  }
  async function history(itemId) {
    selected = itemId;
    const answer = await getJson(`/api/items/${encodeURIComponent(itemId)}`);
    $("history").hidden = false;
    show("history-item", itemId);
    if (!answer.ok) { $("history-attention").textContent = answer.body.error || "?"; return; }
    const item = answer.body;
    const flagged = item.state === "needs_attention";
    $("history-attention").textContent = flagged ? `needs attention (${item.attention.step}): ${item.attention.reason}. ${item.attention.check || ""}` : `state: ${item.state}`;
    $("resolve").hidden = !(flagged && (LEVELS[session.level] || 0) >= LEVELS.operator);
    $("history-events").tBodies[0].replaceChildren(...(item.events || []).map((e) =>
      row([when(e.at), e.from_state, e.to_state, e.step, e.detail])));
    $("history-steps").tBodies[0].replaceChildren(...(item.steps || []).map((s) =>
      row([s.step, s.attempt, when(s.started_at), when(s.finished_at), s.outcome || "open", s.detail])));
  }
  $("resolve").addEventListener("submit", async (event) => {
    event.preventDefault();
    const result = $("resolve-result");
    const reply = await fetch("/api/resolve", {
      method: "POST", credentials: "same-origin",
      headers: { "Content-Type": "application/json", "X-CSRF-Token": session.csrf || "" },
      body: JSON.stringify({ item: selected, outcome: $("resolve-outcome").value, note: $("resolve-note").value }),
    });
    const body = await reply.json().catch(() => ({}));
    result.classList.toggle("error", !reply.ok);
    result.textContent = reply.ok ? `resolved (serial ${body.serial})` : body.error || reply.statusText;
    if (reply.ok) { $("resolve-note").value = ""; await list(); await history(selected); }
  });
  for (const id of ["filter-state", "filter-flagged"]) $(id).addEventListener("change", list);
  $("filter-text").addEventListener("input", list);
  $("filters").addEventListener("submit", (event) => { event.preventDefault(); list(); });
  live((view) => {
    const b = view.boxes || {};
    show("boxes-free", b.free ? `${b.free.length} of ${b.total}` : "");
    const c = view.counters || {};
    const key = [view.item, view.step, c.of_items, c.placed, c.rejected, c.flagged].join("|");
    if (key !== asked) { asked = key; list(); }
  });
}

// -- events -------------------------------------------------------------------------

function eventsPage() {
  let asked = null;
  async function list() {
    const answer = await getJson("/api/event-log");
    if (!answer.ok) {
      $("events-note").textContent = answer.body.error || "?";
      $("events-table").tBodies[0].replaceChildren();
      return;
    }
    $("events-note").textContent = "";
    $("events-table").tBodies[0].replaceChildren(...answer.body.events.map((e) =>
      row([when(e.time), e.kind, e.what, e.cause, e.who], { kind: e.kind })));
  }
  live((view) => {
    const now = (view.attention || []).map((a) => {
      const li = document.createElement("li");
      li.textContent = `${a.what}: ${a.do}`;
      return li;
    });
    if (!now.length) { const li = document.createElement("li"); li.className = "none"; li.textContent = "nothing"; now.push(li); }
    $("attention-now").replaceChildren(...now);
    const c = view.counters || {};
    const key = [view.state, (view.attention || []).length, c.of_items, c.placed, c.rejected, c.flagged].join("|");
    if (key !== asked) { asked = key; list(); }
  });
}

loadSession().then(() => {
  const page = document.body.dataset.page;
  if (page === "item") itemPage();
  else if (page === "items") itemsPage();
  else if (page === "events") eventsPage();
});
