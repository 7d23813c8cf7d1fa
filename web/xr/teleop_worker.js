// The headset's teleop loop, in a dedicated worker (as the console's web/teleop_worker.js):
// the /api/v1/teleop websocket and the drive messages at a steady SEND_HZ run on this thread, which
// the renderer (the page's main thread, where WebXR hands out controller state once a frame)
// cannot hold up. The page posts each frame's controller sample ({type: "sample"}) stamped with
// when it was read; this loop sends the last one every tick with that stamp's age.
//
// Safety: a sample older than INPUT_HOLD_MS drives nothing — the page may be stalled with the
// trigger already let go — and the worker sends zero with the deadman released; when fresh
// samples come again with the trigger still held, driving resumes (the page's own rule that a
// trigger held through a *stop* must be pressed again lives in controls.js). Every refusal the
// server sends reaches the page as {type: "refusal"} so the headset can show it.
"use strict";

const SEND_HZ = 30;
const INPUT_HOLD_MS = 250; // under the server's 300 ms watchdog
const PING_EVERY = 15; // ticks between round-trip probes while not driving (0.5 s)
const STATUS_HZ = 10; // how often the page hears the loop's own state

const t = {
  ws: null, url: null, seq: 0, leaseMine: false, online: false,
  drive: null, sampledAt: -1e12, // the last sample's {linear, angular} (null: not driving) and its epoch ms
  wasDriving: false, lastAcquire: -1e9, ticks: 0, joySent: 0, rttMs: null,
};

const now = () => performance.timeOrigin + performance.now(); // epoch ms: comparable with the page's stamps
function post(msg) { self.postMessage(msg); }

function send(msg) {
  if (t.ws && t.ws.readyState === WebSocket.OPEN) { t.ws.send(JSON.stringify(msg)); return true; }
  return false;
}

function connect() {
  const ws = new WebSocket(t.url);
  t.ws = ws;
  ws.onopen = () => { t.online = true; post({ type: "link", online: true }); };
  ws.onmessage = (ev) => onMessage(JSON.parse(ev.data));
  ws.onclose = () => {
    // The server stopped the robot when the connection went; the page disarms the trigger.
    const was = t.wasDriving;
    t.wasDriving = false; t.leaseMine = false; t.ws = null; t.online = false;
    post({ type: "link", online: false, wasDriving: was });
    setTimeout(connect, 1000);
  };
}

function onMessage(m) {
  if (m.type === "state") {
    t.leaseMine = !!m.you_hold_lease;
    post({ type: "state", state: m, leaseMine: t.leaseMine });
  } else if (m.type === "ack" || m.type === "pong") {
    if (typeof m.client_time_ms === "number") t.rttMs = performance.now() - m.client_time_ms;
    if (m.type === "ack" && !m.ok) { t.leaseMine = false; post({ type: "refusal", text: m.error }); }
  } else if (m.type === "lease") {
    t.leaseMine = !!m.ok;
    if (!m.ok && m.error) post({ type: "refusal", text: m.error });
  } else if (m.type === "estop_reset") {
    post({ type: "estop_reset", ok: !!m.ok, error: m.error || null });
  } else if (m.type === "error") post({ type: "refusal", text: m.error });
}

function stopNow() {
  if (t.wasDriving) send({ type: "joy", seq: t.seq++, client_time_ms: performance.now(), linear: 0, angular: 0, deadman: false });
  send({ type: "stop" });
  t.wasDriving = false;
}

function tick() {
  const ageMs = now() - t.sampledAt;
  const drive = t.drive && ageMs <= INPUT_HOLD_MS ? t.drive : null;
  if (drive) {
    if (!t.leaseMine && performance.now() - t.lastAcquire > 500) {
      t.lastAcquire = performance.now();
      send({ type: "acquire", holder: "xr" });
    }
    if (t.leaseMine) {
      const clamp = (x) => Math.max(-1, Math.min(1, x));
      if (send({ type: "joy", seq: t.seq++, client_time_ms: performance.now(), linear: clamp(drive.linear), angular: clamp(drive.angular), deadman: true })) {
        t.joySent += 1;
        t.wasDriving = true;
      }
    }
  } else if (t.wasDriving) {
    stopNow();
  } else if (t.ticks % PING_EVERY === 0) {
    send({ type: "ping", seq: t.seq, client_time_ms: performance.now() });
  }
  t.ticks += 1;
  if (t.ticks % Math.round(SEND_HZ / STATUS_HZ) === 0) {
    post({ type: "loop", driving: t.wasDriving, inputAgeMs: t.drive ? ageMs : null, joySent: t.joySent, rttMs: t.rttMs });
  }
}

self.onmessage = (ev) => {
  const m = ev.data;
  if (m.type === "start") { t.url = m.url; connect(); setInterval(tick, 1000 / SEND_HZ); }
  else if (m.type === "sample") {
    const had = !!t.drive;
    t.drive = m.drive; t.sampledAt = m.at_ms;
    if (had && !m.drive) tick(); // a release stops now, not at the next tick
  } else if (m.type === "stop") { t.drive = null; stopNow(); }
  else if (m.type === "estop") { t.drive = null; stopNow(); send({ type: "estop" }); }
  else if (m.type === "estop_reset") {
    if (!send({ type: "estop_reset" })) post({ type: "estop_reset", ok: false, error: "not connected to the server" });
  } else if (m.type === "reconnect") { if (t.ws) t.ws.close(); }
};
