// Reality Fusion operator console: drives through the /api/v1/teleop websocket, shows telemetry,
// holds the viser 3D view. Every way an input can end (key/stick/trigger release, window blur,
// hidden tab, dropped connection) sends a stop; the server's 300 ms watchdog backs this up.
"use strict";

const $ = (id) => document.getElementById(id);
const SEND_HZ = 30;
const DRIVE_KEYS = {
  KeyW: [1, 0], ArrowUp: [1, 0], KeyS: [-1, 0], ArrowDown: [-1, 0],
  KeyA: [0, 1], ArrowLeft: [0, 1], KeyD: [0, -1], ArrowRight: [0, -1],
};

const rf = {
  ws: null, seq: 0, leaseMine: false, wantLease: false, rttMs: null, state: null, cfg: null,
  keys: new Set(), stick: null, pad: null, padArmed: false, mode: "free",
  tag: sessionStorage.getItem("rf-console-tag") || Math.random().toString(36).slice(2) + Date.now().toString(36),
  token: sessionStorage.getItem("rf-token") || "",
  wasDriving: false, lastAcquire: -1e9, lastKeepAlive: -1e9,
};
sessionStorage.setItem("rf-console-tag", rf.tag);
window.rf = rf; // for tests and the curious

function headers() {
  const h = { "Content-Type": "application/json" };
  if (rf.token) h.Authorization = "Bearer " + rf.token;
  return h;
}

async function api(method, path, body) {
  const res = await fetch("/api/v1/" + path, { method, headers: headers(), body: body === undefined ? undefined : JSON.stringify(body) });
  if (!res.ok) {
    let msg = res.status + "";
    try { const j = await res.json(); msg = typeof j.detail === "string" ? j.detail : JSON.stringify(j.detail); } catch (e) { /* keep status */ }
    throw Object.assign(new Error(msg), { status: res.status });
  }
  return res.json();
}

function banner(text, kind) {
  const b = $("banner");
  if (!text) { b.hidden = true; return; }
  b.textContent = text; b.className = "banner" + (kind ? " " + kind : ""); b.hidden = false;
  clearTimeout(banner.t); banner.t = setTimeout(() => { b.hidden = true; }, 4000);
}

// ---------------------------------------------------------------- websocket
function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const q = rf.token ? "?token=" + encodeURIComponent(rf.token) : "";
  const ws = new WebSocket(proto + "//" + location.host + "/api/v1/teleop" + q);
  rf.ws = ws;
  ws.onopen = () => { if (rf.wantLease) send({ type: "acquire", holder: "console" }); };
  ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
  ws.onclose = () => {
    // The server has already stopped the robot; a held key must be pressed again after reconnecting.
    stopAll("connection lost");
    rf.leaseMine = false; rf.ws = null; rf.state = null;
    setLink("offline", "console offline");
    setTimeout(connect, 1000);
  };
}

function send(msg) {
  if (rf.ws && rf.ws.readyState === WebSocket.OPEN) { rf.ws.send(JSON.stringify(msg)); return true; }
  return false;
}

function onMessage(m) {
  if (m.type === "state") { rf.state = m; rf.leaseMine = !!m.you_hold_lease; render(); }
  else if (m.type === "ack" || m.type === "pong") {
    rf.rttMs = performance.now() - m.client_time_ms;
    if (m.type === "ack" && !m.ok) { rf.leaseMine = false; if (rf.wasDriving) banner(m.error); }
  } else if (m.type === "lease") {
    rf.leaseMine = !!m.ok;
    if (!m.ok && m.error) { banner(m.error); rf.wantLease = false; }
    render();
  } else if (m.type === "error") banner(m.error);
}

// ---------------------------------------------------------------- inputs
function keyAxes() {
  let v = 0, w = 0;
  for (const k of rf.keys) { const a = DRIVE_KEYS[k]; if (a) { v += a[0]; w += a[1]; } }
  return [Math.max(-1, Math.min(1, v)), Math.max(-1, Math.min(1, w))];
}

// The W3C "standard" layout: left stick (axes 0, 1; forward and left read negative), right trigger
// (button 7) as the deadman. Any other pad's indices mean something else: it needs viewer.gamepad.
const STANDARD_PAD = { linear_axis: 1, angular_axis: 0, deadman_button: 7, invert_linear: true, invert_angular: true };

function padMapping(p) {
  return p.mapping === "standard" ? STANDARD_PAD : (rf.cfg && rf.cfg.gamepad) || null;
}

function padNote(p) {
  const note = $("pad-note");
  note.hidden = !p;
  if (p) note.textContent = `Gamepad "${p.id || "unnamed"}" has no standard button layout, so it does not drive. ` +
    "Set viewer.gamepad (linear_axis, angular_axis, deadman_button) in the server config to use it.";
}

function pollGamepad() {
  // A hidden or unfocused console never drives; after any stop the trigger must be let go and
  // pressed again (a trigger still held through a blur or a stop does not resume the motion).
  const pads = navigator.getGamepads && !document.hidden && document.hasFocus() ? navigator.getGamepads() : [];
  let unmapped = null;
  for (const p of pads) {
    if (!p) continue;
    const m = padMapping(p);
    if (!m) { unmapped = p; continue; }
    const button = p.buttons[m.deadman_button];
    const held = (button ? button.value : 0) > 0.5;
    if (!held) rf.padArmed = true;
    const axis = (i, invert) => (invert ? -1 : 1) * (p.axes[i] || 0);
    rf.pad = { v: axis(m.linear_axis, m.invert_linear), w: axis(m.angular_axis, m.invert_angular), deadman: held && rf.padArmed };
    padNote(null);
    return;
  }
  padNote(unmapped);
  rf.pad = null;
}

function currentInput() {
  if (rf.stick) return { v: rf.stick.v, w: rf.stick.w, deadman: true };
  if (rf.keys.size) { const [v, w] = keyAxes(); return { v, w, deadman: true }; }
  if (rf.pad && rf.pad.deadman) return { v: rf.pad.v, w: rf.pad.w, deadman: true };
  return null;
}

function stopAll(why) {
  rf.keys.clear(); rf.stick = null; rf.padArmed = false; resetKnob();
  send({ type: "stop" });
  if (rf.wasDriving && why) banner("stopped: " + why, "info");
  rf.wasDriving = false;
}

function tick() {
  pollGamepad();
  const input = currentInput();
  const now = performance.now();
  if (input) {
    if (!rf.leaseMine && now - rf.lastAcquire > 500) acquire();
    if (rf.leaseMine) {
      const clamp = (x) => Math.max(-1, Math.min(1, x));
      send({ type: "joy", seq: rf.seq++, client_time_ms: now, linear: clamp(input.v), angular: clamp(input.w), deadman: true });
      rf.wasDriving = true;
    }
  } else if (rf.wasDriving) {
    send({ type: "joy", seq: rf.seq++, client_time_ms: now, linear: 0, angular: 0, deadman: false });
    stopAll();
  } else if (rf.seq % 15 === 0) {
    send({ type: "ping", seq: rf.seq, client_time_ms: now });
  }
  // Holding control while connected and visible keeps the lease (a repeated acquire refreshes it);
  // a hidden page releases it (see visibilitychange) and a closed one lets it lapse.
  if (rf.leaseMine && !document.hidden && now - rf.lastKeepAlive > 1000) {
    rf.lastKeepAlive = now;
    send({ type: "acquire", holder: "console" });
  }
  if (!input) rf.seq++;
}

function releaseLease(why) {
  stopAll(why);
  rf.wantLease = false;
  if (rf.leaseMine) send({ type: "release" });
}

function acquire() { rf.wantLease = true; rf.lastAcquire = performance.now(); send({ type: "acquire", holder: "console" }); }

function onKeyDown(e) {
  if (e.target && e.target.tagName === "INPUT" && e.target.type !== "range") return;
  if (e.code === "Space") { stopAll("space"); e.preventDefault(); e.stopImmediatePropagation(); return; }
  if (e.code === "KeyC" && !e.repeat) { setMode(rf.mode === "follow" ? "free" : "follow"); return; }
  if (DRIVE_KEYS[e.code]) {
    e.preventDefault(); e.stopImmediatePropagation();
    // Auto-repeat of a key held through a stop (blur, reconnect, Space) must not restart driving.
    if (!e.repeat || rf.keys.has(e.code)) rf.keys.add(e.code);
  }
}

function onKeyUp(e) {
  if (DRIVE_KEYS[e.code]) {
    rf.keys.delete(e.code); e.preventDefault(); e.stopImmediatePropagation();
    if (!rf.keys.size) stopAll();
  }
}

function watchWindow(win) {
  win.addEventListener("keydown", onKeyDown, true);
  win.addEventListener("keyup", onKeyUp, true);
  win.addEventListener("blur", () => setTimeout(() => {
    // Focus moving between the console and its own 3D view is not leaving the console.
    if (!document.hasFocus()) stopAll("window lost focus");
  }, 0));
}

// Virtual joystick (pointer events cover mouse, pen and touch).
const joy = $("joystick"), knob = $("knob");
function resetKnob() { knob.style.transform = ""; joy.classList.remove("active"); }
joy.addEventListener("pointerdown", (e) => { joy.setPointerCapture(e.pointerId); joy.classList.add("active"); moveStick(e); });
joy.addEventListener("pointermove", (e) => { if (joy.hasPointerCapture(e.pointerId)) moveStick(e); });
for (const t of ["pointerup", "pointercancel", "lostpointercapture"]) joy.addEventListener(t, () => { if (rf.stick) stopAll(); resetKnob(); });
function moveStick(e) {
  const r = joy.getBoundingClientRect(), R = r.width / 2;
  let dx = e.clientX - (r.left + R), dy = e.clientY - (r.top + R);
  const d = Math.hypot(dx, dy), lim = R - 20;
  if (d > lim) { dx *= lim / d; dy *= lim / d; }
  knob.style.transform = `translate(${dx}px, ${dy}px)`;
  rf.stick = { v: -dy / lim, w: -dx / lim };
}

// ---------------------------------------------------------------- controls
$("estop").addEventListener("click", async () => {
  // Both ways on purpose: a websocket that looks open may be stalled, and a second latch is harmless
  // (the audit log shows the press twice).
  stopAll(); send({ type: "estop" });
  try { await api("POST", "estop", { reason: "console e-stop button" }); } catch (e) { banner(e.message); }
});
$("estop-reset").addEventListener("click", () => api("POST", "estop/reset").catch((e) => banner(e.message)));
$("loc-reset").addEventListener("click", () => api("POST", "localise/reset").catch((e) => banner(e.message)));
$("lease-btn").addEventListener("click", () => {
  if (rf.leaseMine) releaseLease(); else acquire();
});
for (const b of document.querySelectorAll(".seg button")) b.addEventListener("click", () => setMode(b.dataset.mode));
$("route").addEventListener("change", (e) => api("POST", "goals", { route: e.target.value || null }).catch((err) => banner(err.message)));
$("token").addEventListener("change", (e) => { rf.token = e.target.value; sessionStorage.setItem("rf-token", rf.token); if (rf.ws) rf.ws.close(); });

async function setMode(mode, attempt = 0) {
  try {
    await api("PUT", "camera", { mode, console_tag: rf.tag });
    rf.mode = mode;
    for (const b of document.querySelectorAll(".seg button")) b.classList.toggle("on", b.dataset.mode === mode);
  } catch (e) {
    // The 3D view may not have told the server its tag yet (404): try again for a few seconds.
    // Anything else (no token, a study's camera lock) is final.
    if (e.status === 404 && attempt < 60) setTimeout(() => setMode(mode, attempt + 1), 500);
    else banner("camera: " + e.message);
  }
}

function slider(id, fmt, onChange) {
  const el = $(id), out = $(id + "-out");
  el.addEventListener("input", () => { out.textContent = fmt(+el.value); });
  el.addEventListener("change", () => onChange(+el.value));
  return (value) => { if (document.activeElement !== el) { el.value = value; out.textContent = fmt(value); } };
}
const showCapV = slider("cap-v", (x) => x.toFixed(3) + " m/s", () => putCaps());
const showCapW = slider("cap-w", (x) => x.toFixed(2) + " rad/s", () => putCaps());
const showPsize = slider("psize", (x) => (x * 1000).toFixed(0) + " mm", (x) => api("PUT", "view", { point_size_m: x }).catch((e) => banner(e.message)));
function putCaps() {
  api("PUT", "teleop/caps", { max_linear_mps: +$("cap-v").value, max_angular_rps: +$("cap-w").value }).catch((e) => banner(e.message));
}

// ---------------------------------------------------------------- telemetry
function setLink(state, detail) {
  $("link-pill").dataset.state = state; $("link-state").textContent = state; $("link-pill").title = detail || "";
}
const fmt = (x, d) => (x === null || x === undefined ? "—" : x.toFixed(d));

function render() {
  const s = rf.state;
  if (!s) return;
  setLink(s.link_state, s.link_detail);
  $("lease-state").textContent = rf.leaseMine ? "you" : (s.lease_holder || "free");
  $("lease-pill").dataset.mine = rf.leaseMine ? "yes" : "no";
  $("lease-btn").textContent = rf.leaseMine ? "Release" : "Take control";
  $("t-rtt").textContent = fmt(rf.rttMs, 1);
  $("t-age").textContent = s.frames.age_s === null ? "—" : (s.frames.age_s * 1000).toFixed(0);
  $("t-rate").textContent = fmt(s.frames.rate_hz, 1);
  $("t-points").textContent = s.frames.points === null ? "—" : s.frames.points.toLocaleString("en") +
    (s.frames.new_points ? ` · ${s.frames.new_points.toLocaleString("en")} new` : "");
  const ev = s.link_events && s.link_events[s.link_events.length - 1];
  $("t-event").textContent = ev ? ev.kind : "—";
  $("t-event").title = ev ? ev.message : "";
  $("t-battery").textContent = s.battery_v === null ? "—" : s.battery_v.toFixed(2) + " V" + (s.battery_percentage === null ? "" : " · " + (s.battery_percentage * 100).toFixed(0) + " %");
  $("t-cmd-v").textContent = s.commanded_linear_mps.toFixed(3);
  $("t-cmd-w").textContent = s.commanded_angular_rps.toFixed(2);
  $("t-v").textContent = fmt(s.linear_mps, 3);
  $("t-w").textContent = fmt(s.angular_rps, 2);
  $("t-pose").textContent = s.pose_world ? `${s.pose_world.x_m.toFixed(2)}, ${s.pose_world.y_m.toFixed(2)}, ${(s.pose_world.yaw_rad * 180 / Math.PI).toFixed(0)}°` : "—";
  const loc = s.localise;  // map → odom correction: status, fit, how far it moved the twin from odometry
  $("t-loc").textContent = loc.status === "off" ? "off" :
    `${loc.status} · ${fmt(loc.fitness, 2)} · ${loc.correction_m === null ? "—" : (loc.correction_m * 100).toFixed(1)} cm`;
  $("t-loc").dataset.status = loc.status;
  $("t-loc").title = loc.reason + (loc.last_good_age_s === null ? "" : ` (last good ${loc.last_good_age_s.toFixed(1)} s ago)`);
  $("t-reason").textContent = s.estop ? "E-STOP" : s.command_reason;
  document.body.classList.toggle("estopped", s.estop);
  $("estop-reset").hidden = !s.estop;
  showCapV(s.max_linear_mps); showCapW(s.max_angular_rps); showPsize(s.point_size_m);
  const layers = $("layers");
  if (!layers.childElementCount) {
    for (const name of Object.keys(s.layers)) {
      const l = document.createElement("label");
      l.innerHTML = `<input type="checkbox" data-layer="${name}"> ${name}`;
      l.firstChild.addEventListener("change", (e) => api("PUT", "view", { layers: { [name]: e.target.checked } }).catch((err) => banner(err.message)));
      layers.appendChild(l);
    }
  }
  for (const box of layers.querySelectorAll("input")) box.checked = !!s.layers[box.dataset.layer];
}

async function refreshGoals() {
  try {
    const g = await api("GET", "goals");
    const sel = $("route");
    if (sel.options.length === 1) for (const name of Object.keys(g.routes)) sel.add(new Option(name, name));
    if (document.activeElement !== sel) sel.value = g.active_route || "";
    const last = g.events.length ? g.events[g.events.length - 1].message : "";
    $("t-goal").textContent = g.active_route ? (g.next_index === null ? "done" : `T${g.next_index + 1} next`) : "—";
    $("t-goal").title = last;
  } catch (e) { /* the state stream shows the outage */ }
}

// ---------------------------------------------------------------- start-up
async function main() {
  rf.cfg = await api("GET", "config/console");
  $("cap-v").max = rf.cfg.max_linear_mps; $("cap-w").max = rf.cfg.max_angular_rps;
  // A token from the start-up link lives in an HttpOnly cookie that every request carries.
  if (rf.cfg.token_required && !rf.cfg.token_cookie) { $("token").hidden = false; $("token").value = rf.token; }
  // Tell the 3D view which console holds it (viser reads this key on connect), then open it.
  localStorage.setItem("viser-user:rf-console-tag", rf.tag);
  const view = $("view");
  if (rf.cfg.viewer) {
    // The 3D view's websocket goes through this server (same origin, same checks), never to viser directly.
    const wsProto = location.protocol === "https:" ? "wss:" : "ws:";
    view.src = `/viewer/?websocket=${encodeURIComponent(`${wsProto}//${location.host}/viewer/ws`)}&darkMode`;
    view.addEventListener("load", () => { try { watchWindow(view.contentWindow); } catch (e) { /* other origin */ } });
  }
  watchWindow(window);
  document.addEventListener("visibilitychange", () => { if (document.hidden) releaseLease("tab hidden"); });
  window.addEventListener("pagehide", () => stopAll());
  connect();
  setInterval(tick, 1000 / SEND_HZ);
  setInterval(refreshGoals, 1000);
  refreshGoals();
}
main().catch((e) => banner("console start failed: " + e.message));
