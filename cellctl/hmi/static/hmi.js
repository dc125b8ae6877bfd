// The overview: one EventSource on /events (the hub's overviews), the session from /api/session.
// Buttons are shown for the valid commands the user's level allows; the daemon checks again.
"use strict";
const LEVELS = { none: 0, view: 1, operator: 2, maint: 3 };
// PackML states (ISA-TR88.00.02) by the colour category of the panel.
const CATEGORY = {
  Execute: "execute", Idle: "ready", Complete: "ready",
  Held: "held", Suspended: "held",
  Stopped: "stopped", Aborted: "stopped",
  Stopping: "stopping", Aborting: "stopping", Clearing: "stopping",
  Starting: "acting", Resetting: "acting", Holding: "acting", Unholding: "acting",
  Suspending: "acting", Unsuspending: "acting", Completing: "acting",
};
let session = { user: null, level: "none", needs: {} };
let latest = null;

const $ = (id) => document.getElementById(id);
const text = (id, value) => { $(id).textContent = value === null || value === undefined ? "–" : String(value); };

function seconds(s) {
  if (typeof s !== "number") return "–";
  if (s < 120) return `${s.toFixed(0)} s`;
  if (s < 7200) return `${(s / 60).toFixed(0)} min`;
  return `${(s / 3600).toFixed(1)} h`;
}

function render() {
  const v = latest;
  if (!v) return;
  const conn = $("connection");
  if (!v.connected) {
    conn.textContent = `no daemon: ${v.error || "?"}`;
    conn.classList.add("lost");
    text("state", "no daemon");
    $("state").dataset.category = "unknown";
    $("commands").replaceChildren();
    return;
  }
  conn.textContent = "live";
  conn.classList.remove("lost");
  text("state", v.state);
  $("state").dataset.category = CATEGORY[v.state] || "unknown";
  text("unit-mode", v.unit_mode);
  text("in-state", seconds(v.in_state_s));
  for (const lamp of ["red", "amber", "green"]) $(`lamp-${lamp}`).classList.toggle("on", !!(v.stack_light || {})[lamp]);
  text("buzzer", (v.stack_light || {}).buzzer ? "on" : "off");
  const c = v.counters || {};
  text("count-placed", c.placed); text("count-rejected", c.rejected);
  text("count-flagged", c.flagged); text("count-per-hour", c.per_hour);
  text("item", v.item || "none"); text("step", v.step ? `(${v.step})` : "");
  text("boxes", v.boxes && v.boxes.free ? `${v.boxes.free.length} of ${v.boxes.total}` : "–");
  const list = $("attention");
  const rows = (v.attention || []).map((a) => {
    const li = document.createElement("li");
    const what = document.createElement("div"); what.className = "what"; what.textContent = a.what;
    const act = document.createElement("div"); act.className = "do"; act.textContent = a.do;
    li.append(what, act);
    return li;
  });
  if (!rows.length) { const li = document.createElement("li"); li.className = "none"; li.textContent = "nothing"; rows.push(li); }
  list.replaceChildren(...rows);
  text("last-error", v.last_error || "");
  renderCommands(v.commands || []);
}

function renderCommands(valid) {
  const have = LEVELS[session.level] || 0;
  const wanted = session.user ? valid.filter((cmd) => session.needs[cmd] && have >= LEVELS[session.needs[cmd]]) : [];
  const box = $("commands");
  const shown = [...box.children].map((b) => b.dataset.cmd).join(",");
  if (shown === wanted.join(",")) return;
  box.replaceChildren(...wanted.map((cmd) => {
    const b = document.createElement("button");
    b.type = "button"; b.dataset.cmd = cmd;
    b.textContent = cmd[0].toUpperCase() + cmd.slice(1);
    b.addEventListener("click", () => send(cmd));
    return b;
  }));
}

async function send(cmd) {
  const result = $("action-result");
  result.classList.remove("error");
  result.textContent = `${cmd}…`;
  const reply = await fetch("/api/command", {
    method: "POST", credentials: "same-origin",
    headers: { "Content-Type": "application/json", "X-CSRF-Token": session.csrf || "" },
    body: JSON.stringify({ cmd }),
  });
  const body = await reply.json().catch(() => ({}));
  if (reply.ok) {
    result.textContent = `${cmd}: accepted (serial ${body.serial})`;
  } else {
    result.classList.add("error");
    result.textContent = `${cmd}: ${body.error || reply.statusText}`;
    if (reply.status === 401) await loadSession();
  }
}

async function loadSession() {
  const reply = await fetch("/api/session", { credentials: "same-origin" });
  session = await reply.json();
  const logged = !!session.user;
  $("login").hidden = logged;
  $("user").hidden = !logged;
  $("logout").hidden = !logged;
  $("user").textContent = logged ? `${session.user} (${session.level})` : "";
  render();
}

$("login").addEventListener("submit", async (event) => {
  event.preventDefault();
  const result = $("action-result");
  const reply = await fetch("/api/login", {
    method: "POST", credentials: "same-origin", headers: { "Content-Type": "application/json" },
    body: JSON.stringify({ user: $("login-user").value, password: $("login-password").value }),
  });
  $("login-password").value = "";
  const body = await reply.json().catch(() => ({}));
  result.classList.toggle("error", !reply.ok);
  result.textContent = reply.ok ? "" : body.error || "login failed";
  await loadSession();
});

$("logout").addEventListener("click", async () => {
  await fetch("/api/logout", { method: "POST", credentials: "same-origin", headers: { "X-CSRF-Token": session.csrf || "" } });
  await loadSession();
});

const events = new EventSource("/events");
events.addEventListener("overview", (event) => { latest = JSON.parse(event.data); render(); });
events.onerror = () => { $("connection").textContent = "panel unreachable: reconnecting…"; $("connection").classList.add("lost"); };
loadSession();
