// The console's teleop loop, in a dedicated worker: the /api/v1/teleop websocket, the 30 Hz drive
// messages, the lease keep-alive and the round-trip probe run on this thread, which the 3D view
// (same page, same main thread) cannot hold up. The page samples keys, stick and gamepad and posts
// each change here ({type: "input"}); it also posts the latest input every main-thread tick.
//
// Safety: an input the page has not confirmed for INPUT_HOLD_MS is stale — the page may be frozen
// with a key already let go — and drives nothing: the worker sends zero with the deadman released.
// Every way an input ends (release, blur, hidden tab, dropped connection) reaches here as a stop.
"use strict";

const SEND_HZ = 30;
const INPUT_HOLD_MS = 250;  // just under the server's 300 ms watchdog
const KEEPALIVE_MS = 1000;
const RTT_SAMPLES = 300;  // the round trips the telemetry's percentiles are over (10 s of driving)

const t = {
  ws: null, url: null, seq: 0, leaseMine: false, wantLease: false, rtts: [], hidden: false,
  input: null, inputAt: -1e9, wasDriving: false, lastAcquire: -1e9, lastKeepAlive: -1e9,
};

function post(msg) { self.postMessage(msg); }

function send(msg) {
  if (t.ws && t.ws.readyState === WebSocket.OPEN) { t.ws.send(JSON.stringify(msg)); return true; }
  return false;
}

function connect() {
  const ws = new WebSocket(t.url);
  t.ws = ws;
  ws.onopen = () => { post({ type: "link", online: true }); if (t.wantLease) acquire(); };
  ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
  ws.onclose = () => {
    // The server has already stopped the robot; a held key must be pressed again after reconnecting.
    stop("connection lost");
    t.leaseMine = false; t.ws = null;
    post({ type: "link", online: false });
    setTimeout(connect, 1000);
  };
}

function onMessage(m) {
  if (m.type === "state") { t.leaseMine = !!m.you_hold_lease; post({ type: "state", state: m, leaseMine: t.leaseMine, rtt: rttSummary() }); }
  else if (m.type === "ack" || m.type === "pong") {
    if (typeof m.client_time_ms === "number") {
      t.rtts.push(performance.now() - m.client_time_ms);
      if (t.rtts.length > RTT_SAMPLES) t.rtts.shift();
    }
    if (m.type === "ack" && !m.ok) { t.leaseMine = false; if (t.wasDriving) post({ type: "banner", text: m.error }); }
  } else if (m.type === "lease") {
    t.leaseMine = !!m.ok;
    if (!m.ok && m.error) { post({ type: "banner", text: m.error }); t.wantLease = false; }
    post({ type: "lease", leaseMine: t.leaseMine, leaseId: m.ok ? m.lease_id || null : null });
  } else if (m.type === "estop_reset") {
    if (!m.ok) post({ type: "banner", text: "e-stop reset refused: " + m.error });
    // The page dropped every input at the reset (a held key must be pressed again): tell the
    // server it is released, so that the next press drives instead of being refused as held.
    else send({ type: "joy", seq: t.seq++, client_time_ms: performance.now(), linear: 0, angular: 0, deadman: false });
  } else if (m.type === "error") post({ type: "banner", text: m.error });
}

// Command round trip (ms): the last, and the median and 99th percentile of the last RTT_SAMPLES.
function rttSummary() {
  if (!t.rtts.length) return null;
  const sorted = [...t.rtts].sort((a, b) => a - b);
  const at = (q) => sorted[Math.min(sorted.length - 1, Math.floor(q * sorted.length))];
  return { last: t.rtts[t.rtts.length - 1], p50: at(0.5), p99: at(0.99), n: sorted.length };
}

function acquire() { t.wantLease = true; t.lastAcquire = performance.now(); send({ type: "acquire", holder: "console" }); }

// Ends any drive: the input is dropped, a stop sent, and the page told to let go of its inputs
// (a key held through a stop must be pressed again); `why` is shown if the robot was driving.
function stop(why) {
  t.input = null;
  send({ type: "stop" });
  post({ type: "stopped", why: t.wasDriving && why ? why : null });
  t.wasDriving = false;
}

function tick() {
  const now = performance.now();
  const input = t.input && now - t.inputAt <= INPUT_HOLD_MS ? t.input : null;
  if (input) {
    if (!t.leaseMine && now - t.lastAcquire > 500) acquire();
    if (t.leaseMine) {
      const clamp = (x) => Math.max(-1, Math.min(1, x));
      send({ type: "joy", seq: t.seq++, client_time_ms: now, linear: clamp(input.v), angular: clamp(input.w), deadman: true });
      t.wasDriving = true;
    }
  } else if (t.wasDriving) {
    send({ type: "joy", seq: t.seq++, client_time_ms: now, linear: 0, angular: 0, deadman: false });
    send({ type: "stop" });
    t.wasDriving = false;
    // A stale input is kept: once the page answers again with the key still held, driving resumes.
    if (t.input) post({ type: "banner", text: "paused: the page stopped answering", kind: "info" });
  } else if (t.seq % 15 === 0) {
    send({ type: "ping", seq: t.seq, client_time_ms: now });
  }
  // Holding control while connected and visible keeps the lease (a repeated acquire refreshes it);
  // a hidden page releases it and a closed one lets it lapse.
  if (t.leaseMine && !t.hidden && now - t.lastKeepAlive > KEEPALIVE_MS) {
    t.lastKeepAlive = now;
    send({ type: "acquire", holder: "console" });
  }
  if (!input) t.seq++;
}

self.onmessage = (ev) => {
  const m = ev.data;
  if (m.type === "start") { t.url = m.url; connect(); setInterval(tick, 1000 / SEND_HZ); }
  else if (m.type === "input") {
    const had = !!t.input;
    t.input = m.input; t.inputAt = performance.now(); t.hidden = m.hidden;
    if (had && !m.input) tick();  // a release stops now, not at the next tick
  } else if (m.type === "stop") stop(m.why);
  else if (m.type === "estop") { stop(); send({ type: "estop" }); }
  else if (m.type === "estop_reset") { stop(); send({ type: "estop_reset" }); }
  else if (m.type === "acquire") acquire();
  else if (m.type === "release") { stop(m.why); t.wantLease = false; if (t.leaseMine) send({ type: "release" }); }
  else if (m.type === "visibility") t.hidden = m.hidden;
  else if (m.type === "reconnect") { if (t.ws) t.ws.close(); t.url = m.url; }
};
