// The facility's splats: GET /api/v1/scene.spz (already in the world frame), checked before
// Spark gets it, so a missing or truncated download is an error on the page, not a blank view.
import { SplatMesh } from "@sparkjsdev/spark";

const SPZ_MAGIC = 0x5053474e; // "NGSP"

function spzSizes(header) {
  const v = new DataView(header.buffer, header.byteOffset, 16);
  if (v.getUint32(0, true) !== SPZ_MAGIC) throw new Error("scene.spz: not an SPZ stream (bad magic)");
  const version = v.getUint32(4, true), n = v.getUint32(8, true), degree = v.getUint8(12);
  if (version < 2 || version > 3) throw new Error(`scene.spz: version ${version} is not 2 or 3`);
  const k = (degree + 1) * (degree + 1) - 1;
  return { n, expected: 16 + n * (9 + 1 + 3 + 3 + (version >= 3 ? 4 : 3) + 3 * k) };
}

/** The decompressed length, by streaming through the browser's gzip decoder (a truncated stream throws). */
async function checkSpz(bytes) {
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
  const reader = stream.getReader();
  let total = 0, head = new Uint8Array(16), filled = 0;
  try {
    for (;;) {
      const { done, value } = await reader.read();
      if (done) break;
      if (filled < 16) { const take = Math.min(16 - filled, value.length); head.set(value.subarray(0, take), filled); filled += take; }
      total += value.length;
    }
  } catch (e) {
    throw new Error(`scene.spz is truncated or corrupt (${bytes.byteLength} bytes: the gzip stream ends early)`);
  }
  if (filled < 16) throw new Error(`scene.spz is truncated: ${total} bytes is shorter than the SPZ header`);
  const { n, expected } = spzSizes(head);
  if (total !== expected) throw new Error(`scene.spz is truncated or corrupt: ${n} Gaussians need ${expected} bytes, got ${total}`);
  return n;
}

/** lod: the server's `xr` config (rf/config.py XrConfig): a scene above `lod_above_gaussians` gets
 *  Spark's LoD splat tree, built in Spark's worker while the page goes on, and drawn under the
 *  SparkRenderer's per-frame budget. */
export async function loadScene(parent, onProgress, lod) {
  const res = await fetch("/api/v1/scene.spz");
  if (!res.ok) {
    let detail = res.statusText;
    try { detail = (await res.json()).detail; } catch (e) { /* keep the status text */ }
    throw new Error(`no scene: ${res.status} ${detail}`);
  }
  const bytes = new Uint8Array(await res.arrayBuffer());
  onProgress(`checking ${(bytes.byteLength / 1e6).toFixed(1)} MB`);
  const count = await checkSpz(bytes);
  const withLod = !!lod && count > lod.lod_above_gaussians;
  onProgress(`decoding ${count.toLocaleString("en")} Gaussians${withLod ? " and building their LoD tree" : ""}`);
  const mesh = new SplatMesh({ fileBytes: bytes, fileType: "spz", fileName: "scene.spz", lod: withLod || undefined });
  // SPZ stores right-up-back axes; the file holds the world scene so turned (rf/scene/spz_writer.py).
  // A half turn about x undoes it, so the mesh's local frame is the world frame.
  mesh.quaternion.set(1, 0, 0, 0);
  mesh.name = "splats";
  await mesh.initialized;
  parent.add(mesh);
  // What Spark decoded, not what the header said.
  return { mesh, count: withLod ? count : mesh.packedSplats ? mesh.packedSplats.numSplats : 0, headerCount: count,
           bytes: bytes.byteLength, lod: withLod };
}
