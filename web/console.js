// Reality Fusion operator console: samples keys, stick and gamepad, shows telemetry, holds the viser
// 3D view. The teleop websocket runs in teleop_worker.js, on a thread the 3D view cannot hold up;
// this page posts it every input change. Every way an input can end (key/stick/trigger release,
// window blur, hidden tab, dropped connection) sends a stop; the server's 300 ms watchdog backs
// this up. The 3D view runs in a process of its own where the browser allows (viewOrigin); when it
// still leaves this page too little time, the view is degraded, not the driving (governView).
"use strict";

const $ = (id) => document.getElementById(id);
const SAMPLE_HZ = 30;
const DRIVE_KEYS = {
  KeyW: [1, 0], ArrowUp: [1, 0], KeyS: [-1, 0], ArrowDown: [-1, 0],
  KeyA: [0, 1], ArrowLeft: [0, 1], KeyD: [0, -1], ArrowRight: [0, -1],
};

const rf = {
  teleop: null, leaseMine: false, rtt: null, state: null, cfg: null, stream: null, viewOrigin: null,
  keys: new Set(), stick: null, pad: null, padArmed: false, mode: "free", viewStep: 0, viewLateMs: null,
  tag: sessionStorage.getItem("rf-console-tag") || Math.random().toString(36).slice(2) + Date.now().toString(36),
  token: sessionStorage.getItem("rf-token") || "",
  // Several robots: the one this console drives (null: the server's default robot) and all of them.
  robot: sessionStorage.getItem("rf-robot") || null, robots: [],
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

// The picked robot's own route (/api/v1/robots/NAME/...); the default robot's without a pick.
const robotPath = (path) => (rf.robot ? "robots/" + encodeURIComponent(rf.robot) + "/" + path : path);

// ---------------------------------------------------------------- teleop worker
function teleopUrl() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  const params = new URLSearchParams();
  if (rf.token) params.set("token", rf.token);
  if (rf.robot) params.set("robot", rf.robot);
  const q = params.toString() ? "?" + params : "";
  return proto + "//" + location.host + "/api/v1/teleop" + q;
}

function startTeleop() {
  rf.teleop = new Worker("/static/teleop_worker.js");
  rf.teleop.onmessage = (ev) => onTeleop(ev.data);
  rf.teleop.onerror = (e) => banner("the teleop worker failed: " + e.message);
  rf.teleop.postMessage({ type: "start", url: teleopUrl() });
}

function toTeleop(msg) { if (rf.teleop) rf.teleop.postMessage(msg); }

function onTeleop(m) {
  if (m.type === "state") { rf.state = m.state; rf.leaseMine = m.leaseMine; rf.rtt = m.rtt; if (!m.leaseMine) rf.leaseId = null; render(); }
  else if (m.type === "lease") { rf.leaseMine = m.leaseMine; rf.leaseId = m.leaseId; render(); }
  else if (m.type === "stopped") { dropInputs(); if (m.why) banner("stopped: " + m.why, "info"); }
  else if (m.type === "banner") banner(m.text, m.kind);
  else if (m.type === "link" && !m.online) { rf.leaseMine = false; rf.state = null; setLink("offline", "console offline"); }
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

function dropInputs() { rf.keys.clear(); rf.stick = null; rf.padArmed = false; resetKnob(); }

function stopAll(why) { dropInputs(); toTeleop({ type: "stop", why }); }

// The latest input (and whether the page is hidden) to the worker: on every change, and every tick
// (an input it has not heard about for a moment is stale to it: this page may have frozen).
function sample() {
  pollGamepad();
  toTeleop({ type: "input", input: currentInput(), hidden: document.hidden });
}

function releaseLease(why) { dropInputs(); toTeleop({ type: "release", why }); }

function acquire() { toTeleop({ type: "acquire" }); }

function onKeyDown(e) {
  if (e.target && e.target.tagName === "INPUT" && e.target.type !== "range") return;
  if (e.code === "Space") { stopAll("space"); e.preventDefault(); e.stopImmediatePropagation(); return; }
  if (e.code === "KeyC" && !e.repeat) { setMode(rf.mode === "follow" ? "free" : "follow"); return; }
  if (DRIVE_KEYS[e.code]) {
    e.preventDefault(); e.stopImmediatePropagation();
    // Auto-repeat of a key held through a stop (blur, reconnect, Space) must not restart driving.
    if (!e.repeat || rf.keys.has(e.code)) { rf.keys.add(e.code); sample(); }
  }
}

function onKeyUp(e) {
  if (DRIVE_KEYS[e.code]) {
    rf.keys.delete(e.code); e.preventDefault(); e.stopImmediatePropagation();
    if (!rf.keys.size) stopAll(); else sample();
  }
}

function watchWindow(win) {
  win.addEventListener("keydown", onKeyDown, true);
  win.addEventListener("keyup", onKeyUp, true);
  win.addEventListener("blur", checkFocus);
}

// Focus moving between the console and its own 3D view is not leaving the console.
function checkFocus() { setTimeout(() => { if (!document.hasFocus()) stopAll("window lost focus"); }, 0); }

// ---------------------------------------------------------------- the 3D view
// On a loopback name the view opens from the other one (127.0.0.1 ↔ localhost): another site, so
// the browser renders it in a process of its own and a slow view cannot hold up this page's inputs.
// Elsewhere it opens from this origin, and so it does where a token is required: the token's
// cookie belongs to this name (SameSite=Strict), and the view needs it (unless open viewing).
// Either way the two talk by postMessage (view_governor.js).
function viewOrigin() {
  const other = rf.cfg.token_required ? undefined : { "127.0.0.1": "localhost", "localhost": "127.0.0.1" }[location.hostname];
  return other ? `${location.protocol}//${other}${location.port ? ":" + location.port : ""}` : location.origin;
}

function onViewMessage(ev) {
  if (ev.origin !== rf.viewOrigin || ev.source !== $("view").contentWindow) return;
  const m = ev.data || {};
  if (m.type === "rf-view-key") {  // a key pressed while the view has focus
    const e = { code: m.code, repeat: m.repeat, target: null, preventDefault() {}, stopImmediatePropagation() {} };
    (m.kind === "keydown" ? onKeyDown : onKeyUp)(e);
  } else if (m.type === "rf-view-blur") checkFocus();
}

// "whole scene" off: this view keeps the scene's preview (80k splats, 2.5 MB) and is never sent the
// whole scene (23 MB for a 727k-splat room: about 13 s at the view's paced 15 Mbit/s,
// bench_remote_link).
$("whole-scene").addEventListener("change", (e) => {
  api("PUT", "view/splats", { console_tag: rf.tag, detail: e.target.checked ? "whole" : "preview" }).catch((err) => banner(err.message));
});

function toView(msg) { const w = $("view").contentWindow; if (w && rf.viewOrigin) w.postMessage(msg, rf.viewOrigin); }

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
  sample();
}

// ---------------------------------------------------------------- controls
$("estop").addEventListener("click", async () => {
  // Both ways on purpose: a websocket that looks open may be stalled, and a second latch is harmless
  // (the audit log shows the press twice).
  dropInputs(); toTeleop({ type: "estop" });
  // The lease id says the driver pressed it (a study counts only the driver's e-stops).
  try { await api("POST", robotPath("estop"), { reason: "console e-stop button", ...(rf.leaseId ? { lease_id: rf.leaseId } : {}) }); } catch (e) { banner(e.message); }
});
// The reset is the driver's: it goes over the teleop socket, which holds this console's lease (the
// server refuses it, with the reason shown in the banner, while someone else drives).
$("estop-reset").addEventListener("click", () => { dropInputs(); toTeleop({ type: "estop_reset" }); });
$("loc-reset").addEventListener("click", () => api("POST", robotPath("localise/reset")).catch((e) => banner(e.message)));
$("lease-btn").addEventListener("click", () => {
  if (rf.leaseMine) releaseLease(); else acquire();
});
for (const b of document.querySelectorAll(".seg button")) b.addEventListener("click", () => setMode(b.dataset.mode));
$("route").addEventListener("change", (e) => api("POST", robotPath("goals"), { route: e.target.value || null }).catch((err) => banner(err.message)));
$("token").addEventListener("change", (e) => {
  rf.token = e.target.value; sessionStorage.setItem("rf-token", rf.token); toTeleop({ type: "reconnect", url: teleopUrl() });
});

async function setMode(mode, attempt = 0) {
  try {
    await api("PUT", "camera", { mode, console_tag: rf.tag, robot: rf.robot });  // follow: the robot driven here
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
// The live view's budget: the slider's top is the configured ceiling (or, for a view on the server's
// loopback, which has none, UNLIMITED_SLIDER_MBPS), and means "no own ceiling".
const UNLIMITED_SLIDER_MBPS = 50;
const showBudget = slider("budget", (x) => (rf.stream && rf.stream.ceiling_mbps === null && x >= UNLIMITED_SLIDER_MBPS
  ? "no limit" : x.toFixed(1) + " Mbit/s"), (x) => {
  const top = +$("budget").max;
  api("PUT", "view/stream", { console_tag: rf.tag, max_mbps: x >= top ? null : x }).catch((e) => banner(e.message));
});
function putCaps() {
  api("PUT", robotPath("teleop/caps"), { max_linear_mps: +$("cap-v").value, max_angular_rps: +$("cap-w").value }).catch((e) => banner(e.message));
}

// ---------------------------------------------------------------- telemetry
function setLink(state, detail) {
  $("link-pill").dataset.state = state; $("link-state").textContent = state; $("link-pill").title = detail || "";
}
const fmt = (x, d) => (x === null || x === undefined ? "—" : x.toFixed(d));

// The uplink row: "12.4 Mbit/s · 15 Hz · 48 ms · compressedDepth rvl (16UC1) + jpeg colour · throttle 66 ms".
function uplinkText(u) {
  if (!u) return "—";
  const parts = [`${fmt(u.mbps, 1)} Mbit/s`, `${fmt(u.frame_rate_hz, 0)} Hz`, `${fmt(u.frame_age_ms, 0)} ms`, u.transport];
  if (u.throttle_ms) parts.push(`throttle ${u.throttle_ms} ms`);
  return parts.join(" · ");
}

function render() {
  const s = rf.state;
  if (!s) return;
  setLink(s.link_state, s.link_detail);
  $("lease-state").textContent = rf.leaseMine ? "you" : (s.lease_holder || "free");
  $("lease-pill").dataset.mine = rf.leaseMine ? "yes" : "no";
  $("lease-btn").textContent = rf.leaseMine ? "Release" : "Take control";
  $("t-rtt").textContent = rf.rtt ? `${rf.rtt.last.toFixed(0)} · p99 ${rf.rtt.p99.toFixed(0)}` : "—";
  $("t-age").textContent = s.frames.age_s === null ? "—" : (s.frames.age_s * 1000).toFixed(0);
  $("t-rate").textContent = fmt(s.frames.rate_hz, 1);
  // null: not a simulator (a real robot's clock is the wall's)
  const lagOver = s.link_lag_s !== null && s.link_lag_s > s.link_lag_bound_s;
  $("t-lag").textContent = s.link_lag_s === null ? "—" : `${(s.link_lag_s * 1000).toFixed(0)} ms` +
    (lagOver ? ` (over ${(s.link_lag_bound_s * 1000).toFixed(0)})` : "");  // said, not only coloured
  $("t-lag").dataset.over = lagOver ? "yes" : "no";
  $("t-points").textContent = s.frames.points === null ? "—" : s.frames.points.toLocaleString("en") +
    (s.frames.new_points ? ` · ${s.frames.new_points.toLocaleString("en")} new` : "");
  $("t-uplink").textContent = uplinkText(s.uplink);
  $("t-uplink").title = "robot → server: Mbit/s · depth frames a second · age on arrival · transport" +
    (s.uplink && s.uplink.decode_ms !== null ? ` · decode ${s.uplink.decode_ms.toFixed(1)} ms a frame` : "");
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
  // A study trial's condition fixes the layers, caps, route and camera: those controls are off
  // and say why (the server refuses the changes anyway, 409).
  if (s.robots && $("t-robots")) renderRobots(s.robots);  // the row: made by loadRobots
  const lock = (s.study && s.study.lock_reason) || "";
  const locked = [...layers.querySelectorAll("input"), $("cap-v"), $("cap-w"), $("route"), ...document.querySelectorAll(".seg button")];
  for (const el of locked) { el.disabled = !!lock; el.title = lock; }
  $("lock-note").hidden = !lock;
  $("lock-note").textContent = lock ? "Locked: " + lock : "";
  if (s.camera_lock) for (const b of document.querySelectorAll(".seg button")) b.classList.toggle("on", b.dataset.mode === s.camera_lock);
}

// ---------------------------------------------------------------- several robots
const rgb = (c) => `rgb(${c[0]}, ${c[1]}, ${c[2]})`;

// The picker lists the robots (GET /api/v1/robots), each in its colour; shown only with several.
async function loadRobots() {
  // A pick kept in sessionStorage from an earlier server may name a robot this one lacks: without
  // the list (or without that robot) it is dropped, never sent (the socket would close 4404, again
  // on every reconnect, and every route would be 404).
  try { rf.robots = (await api("GET", "robots")).robots; } catch (e) { rf.robot = null; return; }
  if (rf.robots.length < 2) { rf.robot = null; return; }
  if (!rf.robots.some((r) => r.name === rf.robot)) rf.robot = rf.robots[0].name;
  sessionStorage.setItem("rf-robot", rf.robot);
  const sel = $("robot");
  for (const r of rf.robots) {
    const o = new Option(r.name, r.name);
    o.style.color = rgb(r.colour);
    sel.add(o);
  }
  sel.value = rf.robot;
  $("robot-pick").hidden = false;
  // The telemetry's "robots" row exists only with several robots (one robot: the panel as it was).
  const dt = document.createElement("dt"), dd = document.createElement("dd");
  dt.textContent = "robots"; dd.id = "t-robots"; dd.title = "every robot served: its colour, who drives it";
  document.querySelector(".telemetry dl").append(dt, dd);
  showPicked();
  sel.addEventListener("change", () => pickRobot(sel.value));
}

function showPicked() {
  const r = rf.robots.find((x) => x.name === rf.robot);
  if (r) $("robot-swatch").style.background = rgb(r.colour);
}

// Another robot: let go of this one (the socket closes: the server stops it and frees its lease),
// drive and watch the other; the follow camera follows it.
function pickRobot(name) {
  dropInputs();
  rf.robot = name; sessionStorage.setItem("rf-robot", name);
  rf.leaseMine = false; rf.leaseId = null; rf.state = null;
  showPicked();
  toTeleop({ type: "reconnect", url: teleopUrl() });
  if (rf.mode === "follow") setMode("follow");
  $("route").value = "";
  refreshGoals();
}

function renderRobots(robots) {
  const dd = $("t-robots");
  dd.replaceChildren(...robots.map((r) => {
    const span = document.createElement("span");
    const swatch = document.createElement("span");
    swatch.className = "swatch"; swatch.style.background = rgb(r.colour);
    span.append(swatch, `${r.name}${r.name === rf.robot ? " (here)" : ""}: ${r.estop ? "E-STOP" : (r.lease_holder || "free")}`);
    return span;
  }));
}

// What the 3D view's scene is doing: the server sends each view a preview, then the whole scene,
// and counts what the browser has confirmed; until then the view shows little or nothing.
function sceneText(v) {
  if (!v) return "connecting the 3D view…";
  const n = (x) => x.toLocaleString("en");
  const [have, total] = [v.scene_gaussians, v.scene_total_gaussians];
  if (!total) return "no 3DGS scene";
  if (have >= total) return `${n(total)} splats`;
  if (v.splat_detail === "preview") return `preview: ${n(have)} of ${n(total)} splats ("whole scene" off)`;
  const pct = Math.floor((100 * have) / total);
  return have ? `loading: ${n(have)} of ${n(total)} splats (${pct} %), the rest on its way`
    : `loading the scene: 0 of ${n(total)} splats`;
}

async function refreshStream() {
  let views;
  try { views = (await api("GET", "view/stream?console_tag=" + encodeURIComponent(rf.tag))).views; } catch (e) { return; }
  const v = views[0];
  rf.stream = v || null;
  $("t-scene").textContent = sceneText(v);
  if (!v) return;
  const budget = v.budget_mbps === null ? "∞" : v.budget_mbps.toFixed(1);
  const preview = v.scene_gaussians < v.scene_total_gaussians;  // the scene's preview, the rest on its way
  $("t-stream").textContent = `${v.delivered_mbps.toFixed(1)}/${budget} Mbit/s · ${v.rate_hz.toFixed(0)} Hz` +
    (rf.viewStep > 0 ? ` · ≤ ${(1000 / VIEW_STEPS_MS[rf.viewStep]).toFixed(0)} fps` : "") + (preview ? " · preview" : "");
  $("t-stream").title = "delivered / budget · clouds a second · " +
    (preview ? `the scene's preview, ${v.scene_gaussians.toLocaleString("en")} splats for its ` +
      `${v.scene_total_gaussians.toLocaleString("en")}` + (v.splat_detail === "preview"
        ? " (\"whole scene\" is off) · " : " while the rest loads (no live cloud meanwhile) · ") : "") +
    (v.points_per_frame === null ? "" : `${v.points_per_frame.toLocaleString("en")} points a cloud · `) +
    (v.link_mbps === null ? "the link has room" : `the link measured ${v.link_mbps.toFixed(1)} Mbit/s`) +
    (v.far_voxel_m === null ? "" : ` · far field thinned to ${(v.far_voxel_m * 100).toFixed(0)} cm voxels`) +
    (rf.viewStep > 0 ? " · the view renders slowly here: its frame rate is capped so that driving keeps its time" : "");
  if (document.activeElement !== $("whole-scene")) $("whole-scene").checked = v.splat_detail === "whole";
  const top = v.ceiling_mbps === null ? UNLIMITED_SLIDER_MBPS : v.ceiling_mbps;  // on loopback: no ceiling
  $("budget").max = top;
  showBudget(v.override_mbps === null ? top : Math.min(v.override_mbps, top));
}

// ---------------------------------------------------------------- a slow 3D view
// Where the view shares this page's process (a host name that is not loopback, or a browser that
// keeps cross-site frames together), it renders on this page's main thread. How late this page's
// own TICK_MS timer fires says how much of the thread the view leaves. Later than LATE_MS on
// average, the view steps down to a lower frame rate (view_governor.js in the view's page spaces
// its frames) and the panels drop their backdrop blur, which software compositing redraws every
// frame; on time for a while, it steps back up. (A lower render resolution is not on offer: three.js in viser clamps its pixel ratio to ≥ 1,
// and scaling the frame would scale viser's own panels with it.) Driving runs in the worker.
const VIEW_STEPS_MS = [0, 100, 250, 500, 1000];  // least time between the view's frames
const SAME_PROCESS_START_STEP = 2;
const TICK_MS = 100, LATE_MS = 40, ON_TIME_MS = 10, DECIDE_MS = 1500, CALM_MS = 2500;

function setViewStep(step) {
  rf.viewStep = step;
  document.body.classList.toggle("slow-view", step > 0);
  toView({ type: "rf-view-governor", minIntervalMs: VIEW_STEPS_MS[step] });
}

function governView() {
  // A view in this page's own process, loading its scene, must not lock the page out: start held back.
  setViewStep(rf.viewOrigin === location.origin ? SAME_PROCESS_START_STEP : 0);
  rf.viewLateMs = 0;
  let expected = performance.now() + TICK_MS, decided = performance.now(), calmSince = null;
  setInterval(() => {
    const now = performance.now();
    rf.viewLateMs = 0.8 * rf.viewLateMs + 0.2 * Math.max(0, now - expected);
    expected = now + TICK_MS;
    if (now - decided < DECIDE_MS) return;
    if (rf.viewLateMs > LATE_MS && rf.viewStep < VIEW_STEPS_MS.length - 1) {
      const steps = rf.viewLateMs > 10 * LATE_MS ? 2 : 1;  // far behind: two steps at once
      setViewStep(Math.min(rf.viewStep + steps, VIEW_STEPS_MS.length - 1)); decided = now; calmSince = null;
    } else if (rf.viewLateMs < ON_TIME_MS && rf.viewStep > 0) {
      calmSince = calmSince === null ? now : calmSince;
      if (now - calmSince > CALM_MS) { setViewStep(rf.viewStep - 1); decided = now; calmSince = null; }
    } else calmSince = null;
  }, TICK_MS);
}

async function refreshGoals() {
  try {
    const g = await api("GET", robotPath("goals"));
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
  const view = $("view");
  if (rf.cfg.viewer) {
    // The 3D view's websocket goes through this server (same checks), never to viser directly; its
    // rfTag tells the server which console holds the view.
    rf.viewOrigin = viewOrigin();
    const ws = rf.viewOrigin.replace(/^http/, "ws") + "/viewer/ws?rfTag=" + encodeURIComponent(rf.tag);
    window.addEventListener("message", onViewMessage);
    view.src = `${rf.viewOrigin}/viewer/?websocket=${encodeURIComponent(ws)}&darkMode&rfConsole=${encodeURIComponent(location.origin)}`;
    // A reloaded view starts uncapped: tell it the current step; the governing loop starts once.
    view.addEventListener("load", () => { if (rf.viewLateMs === null) governView(); else setViewStep(rf.viewStep); });
  }
  watchWindow(window);
  document.addEventListener("visibilitychange", () => {
    toTeleop({ type: "visibility", hidden: document.hidden });
    if (document.hidden) releaseLease("tab hidden");
  });
  window.addEventListener("pagehide", () => stopAll());
  await loadRobots();
  startTeleop();
  setInterval(sample, 1000 / SAMPLE_HZ);
  setInterval(refreshGoals, 1000);
  setInterval(refreshStream, 1000);
  refreshGoals();
}
main().catch((e) => banner("console start failed: " + e.message));
