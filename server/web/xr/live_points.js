// The live fused cloud over /api/v1/live/points (binary, rf/fusion/cloud_packet.py): one
// THREE.Points in the world frame, refilled in place from each message (latest wins server-side).
import * as THREE from "three";

const HEADER_BYTES = 40;
const MAGIC = 0x434c4652; // "RFLC" little-endian

export class LivePoints {
  constructor(parent, budget, stats) {
    this.budget = budget;
    this.stats = stats; // {messages, points, ingestMs: [], bytes, lastSeq, skipped}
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
      this.ingest(ev.data);
    };
    ws.onclose = () => setTimeout(() => this.connect(), 1000);
    this.ws = ws;
  }

  /** Decode one message into the geometry; its JavaScript time is recorded in stats.ingestMs. */
  ingest(buffer) {
    const t0 = performance.now();
    const view = new DataView(buffer);
    if (buffer.byteLength < HEADER_BYTES || view.getUint32(0, true) !== MAGIC) { this.stats.error = "bad live-cloud message"; return; }
    const n = Math.min(view.getUint32(8, true), this.budget);
    const seq = view.getUint32(12, true);
    const stamp = view.getFloat64(16, true);
    const ox = view.getFloat32(24, true), oy = view.getFloat32(28, true), oz = view.getFloat32(32, true);
    const step = view.getFloat32(36, true);
    const total = view.getUint32(8, true);
    const q = new Int16Array(buffer, HEADER_BYTES, 3 * total);
    const rgb = new Uint8Array(buffer, HEADER_BYTES + 6 * total, 3 * total);
    const p = this.positions;
    for (let i = 0; i < 3 * n; i += 3) {
      p[i] = ox + step * q[i];
      p[i + 1] = oy + step * q[i + 1];
      p[i + 2] = oz + step * q[i + 2];
    }
    this.colors.set(rgb.subarray(0, 3 * n));
    this.posAttr.clearUpdateRanges(); this.posAttr.addUpdateRange(0, 3 * n); this.posAttr.needsUpdate = true;
    this.colAttr.clearUpdateRanges(); this.colAttr.addUpdateRange(0, 3 * n); this.colAttr.needsUpdate = true;
    this.points.geometry.setDrawRange(0, n);
    const s = this.stats;
    if (s.lastSeq !== null && seq > s.lastSeq + 1) s.skipped += seq - s.lastSeq - 1;
    s.lastSeq = seq; s.messages += 1; s.points = n; s.bytes = buffer.byteLength; s.stamp_s = stamp;
    s.ingestMs.push(performance.now() - t0);
    if (s.ingestMs.length > 300) s.ingestMs.shift();
  }
}
