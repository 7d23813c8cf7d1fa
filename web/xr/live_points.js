// The live fused cloud over /api/v1/live/points (binary, rf/fusion/cloud_packet.py): one
// THREE.Points in the world frame, refilled in place from each message (latest wins server-side).
import * as THREE from "three";

const HEADER_BYTES = 40;
const MAGIC = 0x434c4652; // "RFLC" little-endian
const VERSION = 2;
const DEFLATED = 1; // flags bit: the arrays after the header are one raw deflate stream

/** A deflated message's arrays inflated (the browser's own DecompressionStream), header kept. */
async function inflate(buffer) {
  const stream = new Blob([new Uint8Array(buffer, HEADER_BYTES)]).stream().pipeThrough(new DecompressionStream("deflate-raw"));
  const arrays = new Uint8Array(await new Response(stream).arrayBuffer());
  const out = new Uint8Array(HEADER_BYTES + arrays.byteLength);
  out.set(new Uint8Array(buffer, 0, HEADER_BYTES));
  out.set(arrays, HEADER_BYTES);
  return out.buffer;
}

export class LivePoints {
  constructor(parent, budget, stats) {
    this.budget = budget;
    this.stats = stats; // {messages, points, ingestMs: [], inflateMs: [], bytes, lastSeq, skipped}
    this.inflating = Promise.resolve(); // deflated messages inflate in turn: they are shown in order
    this.positions = new Float32Array(3 * budget);
    this.colors = new Uint8Array(3 * budget);
    const geometry = new THREE.BufferGeometry();
    this.posAttr = new THREE.BufferAttribute(this.positions, 3).setUsage(THREE.DynamicDrawUsage);
    this.colAttr = new THREE.BufferAttribute(this.colors, 3, true).setUsage(THREE.DynamicDrawUsage);
    geometry.setAttribute("position", this.posAttr);
    geometry.setAttribute("color", this.colAttr);
    geometry.setDrawRange(0, 0);
    this.material = new THREE.PointsMaterial({ size: 0.012, vertexColors: true, sizeAttenuation: true });
    this.points = new THREE.Points(geometry, this.material);
    this.points.frustumCulled = false; // the bounds change every frame
    this.points.name = "live";
    parent.add(this.points);
    this.connect();
  }

  connect() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const ws = new WebSocket(`${proto}//${location.host}/api/v1/live/points?max_points=${this.budget}`);
    ws.binaryType = "arraybuffer";
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") { this.stats.error = JSON.parse(ev.data).error; return; }
      this.receive(ev.data);
    };
    ws.onclose = () => setTimeout(() => this.connect(), 1000);
    this.ws = ws;
  }

  /** One message off the socket: inflated first when deflated (a page beyond the server's loopback). */
  receive(buffer) {
    if (buffer.byteLength < HEADER_BYTES || !(new DataView(buffer).getUint16(6, true) & DEFLATED)) { this.ingest(buffer); return; }
    this.inflating = this.inflating.then(async () => {
      const t0 = performance.now();
      const whole = await inflate(buffer);
      this.stats.inflateMs.push(performance.now() - t0);
      if (this.stats.inflateMs.length > 300) this.stats.inflateMs.shift();
      this.ingest(whole, buffer.byteLength);
    }).catch((e) => { this.stats.error = `a deflated live-cloud message does not inflate: ${e}`; });
  }

  /** Decode one message into the geometry; its JavaScript time is recorded in stats.ingestMs.
   * `wireBytes`: its size on the socket, when that differs (deflated). */
  ingest(buffer, wireBytes = buffer.byteLength) {
    const t0 = performance.now();
    const view = new DataView(buffer);
    if (buffer.byteLength < HEADER_BYTES || view.getUint32(0, true) !== MAGIC || view.getUint16(4, true) !== VERSION) {
      this.stats.error = "bad live-cloud message"; return;
    }
    const total = view.getUint32(8, true);
    if (buffer.byteLength !== HEADER_BYTES + 8 * total) { this.stats.error = "bad live-cloud message length"; return; }
    // The server keeps to this page's budget (past it, the oldest points would be cut).
    const n = Math.min(total, this.budget);
    const seq = view.getUint32(12, true);
    const stamp = view.getFloat64(16, true);
    const ox = view.getFloat32(24, true), oy = view.getFloat32(28, true), oz = view.getFloat32(32, true);
    const step = view.getFloat32(36, true);
    // Positions: three int16 planes of wrapping deltas; colours: RGB565 (cloud_packet.py's layout).
    const d = new Int16Array(buffer, HEADER_BYTES, 3 * total);
    const rgb565 = new Uint16Array(buffer, HEADER_BYTES + 6 * total, total);
    const p = this.positions, c = this.colors;
    let x = 0, y = 0, z = 0;
    for (let i = 0; i < n; i++) {
      x = (x + d[i]) << 16 >> 16;
      y = (y + d[total + i]) << 16 >> 16;
      z = (z + d[2 * total + i]) << 16 >> 16;
      p[3 * i] = ox + step * x;
      p[3 * i + 1] = oy + step * y;
      p[3 * i + 2] = oz + step * z;
      const v = rgb565[i], r = v >> 11, g = (v >> 5) & 63, b = v & 31;
      c[3 * i] = (r << 3) | (r >> 2);
      c[3 * i + 1] = (g << 2) | (g >> 4);
      c[3 * i + 2] = (b << 3) | (b >> 2);
    }
    this.posAttr.clearUpdateRanges(); this.posAttr.addUpdateRange(0, 3 * n); this.posAttr.needsUpdate = true;
    this.colAttr.clearUpdateRanges(); this.colAttr.addUpdateRange(0, 3 * n); this.colAttr.needsUpdate = true;
    this.points.geometry.setDrawRange(0, n);
    const s = this.stats;
    if (s.lastSeq !== null && seq > s.lastSeq + 1) s.skipped += seq - s.lastSeq - 1;
    s.lastSeq = seq; s.messages += 1; s.points = n; s.bytes = wireBytes; s.stamp_s = stamp;
    s.ingestMs.push(performance.now() - t0);
    if (s.ingestMs.length > 300) s.ingestMs.shift();
  }
}
