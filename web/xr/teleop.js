// The page's side of the headset's teleop loop (teleop_worker.js runs the websocket and the
// steady 30 Hz sending): each XR frame hands its controller sample over with the time it was
// read; the worker answers with the telemetry, every refusal, and its own state (driving, the age
// of the sample it is sending). The server's TeleopArbiter clamps, ramps and runs the 300 ms
// watchdog; neither side keeps a command alive on its own.
export class Teleop {
  /** robotApi(path): the driven robot's /api/v1 path; handlers: {state(s | null), refusal(text),
   * linkLost(wasDriving), resetReply({ok, error})} */
  constructor(token, robotApi, handlers) {
    this.robotApi = robotApi;
    this.handlers = handlers;
    this.leaseMine = false;
    this.online = false;
    this.driving = false;
    this.inputAgeMs = null; // age of the sample the worker last sent (null: no drive input)
    this.joySent = 0;
    this.rttMs = null;
    this.refusal = null; // {text, at}: the server's last refusal of this headset's input
    this.worker = new Worker("/xr/teleop_worker.js");
    this.worker.onmessage = (ev) => this.onMessage(ev.data);
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const q = token ? "?token=" + encodeURIComponent(token) : "";
    this.worker.postMessage({ type: "start", url: proto + "//" + location.host + robotApi("teleop") + q });
  }

  onMessage(m) {
    if (m.type === "state") { this.leaseMine = m.leaseMine; this.handlers.state(m.state); }
    else if (m.type === "loop") { this.driving = m.driving; this.inputAgeMs = m.inputAgeMs; this.joySent = m.joySent; this.rttMs = m.rttMs; }
    else if (m.type === "refusal") { this.refusal = { text: m.text, at: performance.now() }; this.handlers.refusal(m.text); }
    else if (m.type === "link") {
      this.online = m.online;
      if (!m.online) { this.leaseMine = false; this.driving = false; this.handlers.state(null); this.handlers.linkLost(m.wasDriving); }
    } else if (m.type === "estop_reset") this.handlers.resetReply(m);
  }

  /** One frame's sample: `drive` {linear, angular} in [-1, 1] while the deadman is held, else null. */
  sample(drive) {
    this.worker.postMessage({ type: "sample", drive, at_ms: performance.timeOrigin + performance.now() });
  }

  stop() { this.worker.postMessage({ type: "stop" }); this.driving = false; }

  /** Latch the e-stop: over the socket, and over REST with the reason (the audit and the HUD show it). */
  async estop(reason, token) {
    this.worker.postMessage({ type: "estop" });
    const headers = { "Content-Type": "application/json" };
    if (token) headers.Authorization = "Bearer " + token;
    try {
      await fetch(this.robotApi("estop"), { method: "POST", headers, body: JSON.stringify({ reason }) });
    } catch (e) { this.handlers.refusal("e-stop request failed: " + e.message); }
  }

  /** Ask the server to reset the e-stop (contract: {"type": "estop_reset"} on the teleop socket). */
  resetEstop() { this.worker.postMessage({ type: "estop_reset" }); }

  /** Drop the websocket (it reconnects after 1 s), as a lost Wi-Fi link would. */
  reconnect() { this.worker.postMessage({ type: "reconnect" }); }
}
