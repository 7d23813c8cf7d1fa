// The teleop websocket client (/api/v1/teleop), as the console uses it: acquire the lease, stream
// joystick messages while the deadman is held, send stop on every way an input can end. The
// server's TeleopArbiter clamps, ramps and runs the 300 ms watchdog; this side never keeps a
// command alive on its own.
export class Teleop {
  constructor(token, onState, onError, onClose) {
    this.token = token;
    this.onState = onState;
    this.onError = onError;
    this.onClose = onClose;
    this.ws = null;
    this.seq = 0;
    this.leaseMine = false;
    this.state = null;
    this.rttMs = null;
    this.driving = false;
    this.lastAcquire = -1e9;
    this.connect();
  }

  connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const q = this.token ? "?token=" + encodeURIComponent(this.token) : "";
    const ws = new WebSocket(proto + "//" + location.host + "/api/v1/teleop" + q);
    this.ws = ws;
    ws.onmessage = (ev) => this.onMessage(JSON.parse(ev.data));
    ws.onclose = () => {
      // The server stopped the robot when the connection went; the deadman must be pressed again.
      this.driving = false; this.leaseMine = false; this.ws = null; this.state = null;
      this.onState(null);
      this.onClose();
      setTimeout(() => this.connect(), 1000);
    };
  }

  send(msg) {
    if (this.ws && this.ws.readyState === WebSocket.OPEN) { this.ws.send(JSON.stringify(msg)); return true; }
    return false;
  }

  onMessage(m) {
    if (m.type === "state") { this.state = m; this.leaseMine = !!m.you_hold_lease; this.onState(m); }
    else if (m.type === "ack" || m.type === "pong") {
      this.rttMs = performance.now() - m.client_time_ms;
      if (m.type === "ack" && !m.ok) { this.leaseMine = false; if (this.driving) this.onError(m.error); }
    } else if (m.type === "lease") {
      this.leaseMine = !!m.ok;
      if (!m.ok && m.error) this.onError(m.error);
    } else if (m.type === "error") this.onError(m.error);
  }

  /** Called every tick with the operator's drive input or null (deadman not held). */
  tick(input) {
    const now = performance.now();
    if (input) {
      if (!this.leaseMine && now - this.lastAcquire > 500) {
        this.lastAcquire = now;
        this.send({ type: "acquire", holder: "xr" });
      }
      if (this.leaseMine) {
        const clamp = (x) => Math.max(-1, Math.min(1, x));
        this.send({ type: "joy", seq: this.seq++, client_time_ms: now, linear: clamp(input.linear), angular: clamp(input.angular), deadman: true });
        this.driving = true;
      }
    } else if (this.driving) {
      this.stop();
    } else if (this.seq++ % 15 === 0) {
      this.send({ type: "ping", seq: this.seq, client_time_ms: now });
    }
  }

  stop() {
    if (this.driving) this.send({ type: "joy", seq: this.seq++, client_time_ms: performance.now(), linear: 0, angular: 0, deadman: false });
    this.send({ type: "stop" });
    this.driving = false;
  }

  async estop(reason) {
    this.stop();
    this.send({ type: "estop" });
    const headers = { "Content-Type": "application/json" };
    if (this.token) headers.Authorization = "Bearer " + this.token;
    try {
      await fetch("/api/v1/estop", { method: "POST", headers, body: JSON.stringify({ reason }) });
    } catch (e) { this.onError("e-stop request failed: " + e.message); }
  }
}
