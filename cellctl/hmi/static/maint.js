// The maintenance page: one EventSource on /maint/events (joints, tool pose, homing, motion, I/O),
// the session from /api/session.  The controls are drawn for a maint login only; the daemon checks
// every action again against the user's own groups.
//
// Hold-to-run: while a jog button is held the page sends a keep-alive every pendant.keepalive_ms
// (POST /api/maint/jog, a new hold id per press, seq counting from 0).  The daemon stops the arm by
// itself 200 ms after the last keep-alive (its deadman), so letting go, closing the tab or losing the
// network stops the jog even if nothing else is sent; the page still sends jog_stop when the button is
// let go or the page is hidden or closed, for the quickest stop.
"use strict";
const LEVELS = { none: 0, view: 1, operator: 2, maint: 3 };
const SPEEDS = [1, 2, 5, 10, 20, 30];
const MODES = ["production", "maintenance", "manual"];
const INPUT_WORDS = {
  estop_healthy: ["E-stop chain closed", "E-stop chain OPEN"],
  door_closed: ["door closed", "door OPEN"],
  air_pressure_ok: ["air pressure ok", "air pressure LOW"],
};
let session = { user: null, level: "none" };
let view = null;
let drawn = "";  // what the controls were drawn for (joints, outputs, level): redrawn only when it changes
let hold = null;  // the press under way: {id, seq, motion, button, timer, inflight, ended}

const $ = (id) => document.getElementById(id);
const text = (id, value) => { $(id).textContent = value === null || value === undefined ? "–" : String(value); };
const maint = () => !!session.user && (LEVELS[session.level] || 0) >= LEVELS.maint;

function make(tag, props = {}, children = []) {
  const node = Object.assign(document.createElement(tag), props);
  node.append(...children);
  return node;
}

function say(message, error = false) {
  $("result").textContent = message;
  $("result").classList.toggle("error", error);
}

async function post(path, body, keepalive = false) {
  try {
    const reply = await fetch(path, {
      method: "POST", credentials: "same-origin", keepalive,
      headers: { "Content-Type": "application/json", "X-CSRF-Token": session.csrf || "" },
      body: JSON.stringify(body),
    });
    return { ok: reply.ok, status: reply.status, body: await reply.json().catch(() => ({})) };
  } catch (err) {
    return { ok: false, status: 0, body: { error: `panel unreachable: ${err.message || err}` } };
  }
}

async function act(what, path, body) {
  say(`${what}…`);
  const reply = await post(path, body);
  if (reply.ok) say(`${what}: accepted${reply.body.serial ? ` (serial ${reply.body.serial})` : ""}`);
  else say(`${what}: ${reply.body.error || reply.status}`, true);
}

// -- the hold-to-run pendant -------------------------------------------------------------

function holdId() {
  const bytes = new Uint8Array(16);
  crypto.getRandomValues(bytes);
  return [...bytes].map((b) => b.toString(16).padStart(2, "0")).join("");
}

function press(event, button, motion) {
  event.preventDefault();
  if (event.button !== undefined && event.button !== 0) return;
  release();  // another button still held (a second finger): its jog ends first
  try { button.setPointerCapture(event.pointerId); } catch (_) { /* a synthetic event */ }
  const period = ((view && view.pendant) || {}).keepalive_ms || 100;
  hold = { id: holdId(), seq: 0, motion, button, inflight: 0, ended: false };
  hold.timer = setInterval(keepalive, period);
  button.classList.add("held");
  keepalive();
}

function keepalive() {
  const h = hold;
  if (!h || h.ended || h.inflight >= 2) return;
  const seq = h.seq++;
  h.inflight++;
  post("/api/maint/jog", { hold: h.id, seq, ...h.motion }).then((reply) => {
    if (!reply.ok && reply.body.code !== "late" && hold === h && !h.ended) {
      // The panel or the daemon ended this press: nothing more is sent until the next press.
      h.ended = true;
      clearInterval(h.timer);
      h.button.classList.remove("held");
      say(`jog: ${reply.body.error || reply.status}`, true);
    }
  }).finally(() => { h.inflight--; });
}

function release() {  // the button let go, the page hidden or closed
  const h = hold;
  if (!h) return;
  hold = null;
  clearInterval(h.timer);
  h.button.classList.remove("held");
  // keepalive: the request goes out even while the page is being closed.
  post("/api/maint/jog_stop", { hold: h.id }, true).then((reply) => {
    if (!h.ended && !reply.ok) say(`jog stop: ${reply.body.error || reply.status}`, true);
  });
}

// A hold-to-run button: ``data`` names it (data-joint / data-axis, data-direction), ``motion()`` is
// what each keep-alive asks for (read at the press: the speed and frame chosen then).
function jogButton(label, data, motion) {
  const button = make("button", { type: "button", className: "jog", textContent: label });
  for (const [key, value] of Object.entries(data)) button.dataset[key] = String(value);
  button.addEventListener("pointerdown", (event) => press(event, button, motion()));
  for (const name of ["pointerup", "pointercancel", "lostpointercapture"]) {
    button.addEventListener(name, () => { if (hold && hold.button === button) release(); });
  }
  button.addEventListener("contextmenu", (event) => event.preventDefault());
  return button;
}

addEventListener("pagehide", () => release());
addEventListener("blur", () => release());
document.addEventListener("visibilitychange", () => { if (document.visibilityState !== "visible") release(); });

// -- drawing -----------------------------------------------------------------------------

function drawControls(v) {
  const joints = Object.keys(v.joints_deg || {});
  const outputs = Object.keys(v.outputs || {});
  const key = [joints.join(","), outputs.join(","), session.level, session.user].join("|");
  if (key === drawn) return;
  drawn = key;
  const controls = maint();
  $("no-controls").hidden = controls || !session.user;
  $("jog-speed-row").hidden = !controls;
  $("cart").hidden = !controls;
  const speed = $("jog-speed");
  if (controls && !speed.options.length) {
    const max = (v.pendant || {}).max_speed_deg_s || 30;
    for (const s of SPEEDS.filter((s) => s <= max)) speed.append(make("option", { value: String(s), textContent: String(s), selected: s === 5 }));
  }
  $("joints").replaceChildren(...joints.map((name) => make("tr", { id: `joint-${name}` }, [
    make("td", { textContent: name }),
    make("td", { className: "num position" }),
    make("td", { className: "homed" }),
    make("td", { className: "homing" }),
    make("td", { className: "ctl" }, controls ? [
      jogButton(`${name} −`, { joint: name, direction: -1 }, () => ({ joint: name, speed_deg_s: -Number(speed.value) })),
      jogButton(`${name} +`, { joint: name, direction: 1 }, () => ({ joint: name, speed_deg_s: Number(speed.value) })),
      make("button", { type: "button", className: "home", textContent: "Home", onclick: () => act(`home ${name}`, "/api/maint/home", { joint: name }) }),
    ] : []),
  ])));
  $("home-row").replaceChildren(...(controls ? [make("button", {
    type: "button", id: "home-all", textContent: "Home all", onclick: () => act("home all", "/api/maint/home", { joint: null }),
  })] : []));
  $("modes").replaceChildren(...(controls ? MODES.map((mode) => {
    const button = make("button", { type: "button", className: "mode", textContent: mode[0].toUpperCase() + mode.slice(1),
                                    onclick: () => act(`mode ${mode}`, "/api/maint/mode", { mode }) });
    button.dataset.mode = mode;
    return button;
  }) : []));
  if (controls) {
    const pendant = v.pendant || {};
    const frame = $("cart-frame");
    if (!frame.options.length) for (const f of pendant.frames || ["world", "hand"]) frame.append(make("option", { value: f, textContent: f }));
    $("cart-buttons").replaceChildren(...(pendant.axes || ["x", "y", "z", "rz"]).flatMap((axis) => [-1, 1].map((direction) =>
      jogButton(`${axis} ${direction < 0 ? "−" : "+"}`, { axis, direction }, () => ({ axis, frame: frame.value, direction })))));
    $("cart-note").textContent = `In steps of ${pendant.cart_step_mm} mm (rz: ${pendant.cart_step_deg}°): letting go ends the motion at the end of the step under way.`;
  }
  $("outputs").replaceChildren(...outputs.map((name) => make("tr", { id: `output-${name}` }, [
    make("td", { textContent: name }),
    make("td", { className: "value" }),
    make("td", { className: "ctl" }, controls ? [true, false].map((on) => make("button", {
      type: "button", className: "force", textContent: on ? "On" : "Off",
      onclick: () => act(`force ${name}=${on ? 1 : 0}`, "/api/maint/force", { name, on }),
    })) : []),
  ])));
}

function render() {
  const v = view;
  if (!v) return;
  const conn = $("connection");
  if (v.waiting) return;  // the stream's first poll has not answered yet
  if (!v.connected) {
    conn.textContent = `no daemon: ${v.error || "?"}`;
    conn.classList.add("lost");
    for (const id of ["state", "unit-mode", "drives", "motion"]) text(id, "–");
    return;
  }
  conn.textContent = "live";
  conn.classList.remove("lost");
  drawControls(v);
  text("state", v.state);
  text("unit-mode", v.unit_mode);
  text("drives", v.drives_enabled === undefined || v.drives_enabled === null ? "–" : v.drives_enabled ? "enabled" : "off");
  text("motion", v.motion_detail ? `${v.motion}: ${v.motion_detail}` : v.motion || "–");
  const ended = (v.jog || {}).ended;
  text("motion-error", v.motion_error || (ended && v.motion === "idle" ? `last jog: ${ended}` : ""));
  $("motion-error").classList.toggle("last-error", !!v.motion_error);
  for (const button of $("modes").children) button.classList.toggle("current", (v.unit_mode || "").toLowerCase() === button.dataset.mode);
  for (const [name, deg] of Object.entries(v.joints_deg || {})) {
    const row = $(`joint-${name}`);
    if (!row) continue;
    row.querySelector(".position").textContent = typeof deg === "number" ? deg.toFixed(2) : "–";
    row.querySelector(".homed").textContent = (v.homed || {})[name] ? "yes" : "no";
    row.querySelector(".homing").textContent = (v.homing_joints || {})[name] || "";
  }
  text("homing-error", v.homing_error || "");
  const pose = v.tool_pose;
  $("pose").replaceChildren(...(pose ? [["x", pose.x_mm, "mm"], ["y", pose.y_mm, "mm"], ["z", pose.z_mm, "mm"],
    ["roll", pose.roll_deg, "°"], ["pitch", pose.pitch_deg, "°"], ["yaw", pose.yaw_deg, "°"]]
    .flatMap(([k, value, unit]) => [make("dt", { textContent: k }), make("dd", { id: `pose-${k}`, textContent: `${Number(value).toFixed(unit === "mm" ? 1 : 2)} ${unit}` })])
    : [make("dd", { textContent: "no pose (the servo link does not answer)" })]));
  const inputs = v.inputs || {};
  $("inputs").replaceChildren(...Object.entries(inputs).flatMap(([name, value]) => {
    let shown = value;
    if (INPUT_WORDS[name]) shown = INPUT_WORDS[name][value ? 0 : 1];
    else if (Array.isArray(value)) shown = value.map((x) => (x ? "1" : "0")).join(" ");
    else if (value && typeof value === "object") shown = Object.entries(value).map(([k, x]) => `${k}=${x ? 1 : 0}`).join(" ") || "–";
    return [make("dt", { textContent: name }), make("dd", { textContent: String(shown), className: INPUT_WORDS[name] && !value ? "bad" : "" })];
  }));
  if (!Object.keys(inputs).length) $("inputs").append(make("dd", { textContent: v.dry_run ? "dry run: no coupler" : "–" }));
  for (const [name, on] of Object.entries(v.outputs || {})) {
    const row = $(`output-${name}`);
    if (!row) continue;
    row.querySelector(".value").textContent = on ? "on" : "off";
    row.classList.toggle("on", !!on);
  }
}

async function loadSession() {
  const reply = await fetch("/api/session", { credentials: "same-origin" });
  session = await reply.json();
  $("user").textContent = session.user ? `${session.user} (${session.level})` : "";
  $("login-link").hidden = !!session.user;
  if (!session.user) {
    $("connection").textContent = "log in on the overview to see the maintenance page";
    return;
  }
  const events = new EventSource("/maint/events");
  events.addEventListener("maint", (event) => { view = JSON.parse(event.data); render(); });
  events.onerror = () => { $("connection").textContent = "panel unreachable: reconnecting…"; $("connection").classList.add("lost"); };
}

loadSession();
