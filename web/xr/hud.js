// Text in the world, drawn into canvases that are textures on planes: the wrist panel (status
// lines and toasts, on the left controller inside XR; a corner overlay on a flat page) and the
// head-locked banner (what stops the robot, in front of the eyes inside XR; the page's #banner
// element outside). Both keep the text they last drew (`lines`, `text`) for tests.
import * as THREE from "three";

const FONT = "DejaVu Sans, sans-serif";

function textPanel(canvas, width_m, height_m) {
  const texture = new THREE.CanvasTexture(canvas);
  texture.colorSpace = THREE.SRGBColorSpace;
  const plane = new THREE.Mesh(new THREE.PlaneGeometry(width_m, height_m),
    new THREE.MeshBasicMaterial({ map: texture, transparent: true, depthTest: false }));
  plane.renderOrder = 10; // over the splats and points: a reason hidden behind a wall is no reason
  return { texture, plane };
}

/** Lines of `text` that fit `width_px` in the context's current font. */
function wrap(g, text, width_px) {
  const out = [];
  let line = "";
  for (const word of text.split(" ")) {
    const next = line ? line + " " + word : word;
    if (line && g.measureText(next).width > width_px) { out.push(line); line = word; } else line = next;
  }
  if (line) out.push(line);
  return out;
}

const W = 512, H = 448;

export class Hud {
  constructor(overlayParent) {
    this.canvas = document.createElement("canvas");
    this.canvas.width = W; this.canvas.height = H;
    this.canvas.id = "hud";
    overlayParent.appendChild(this.canvas);
    const { texture, plane } = textPanel(this.canvas, 0.16, 0.14);
    this.texture = texture;
    // Above the left wrist, tilted toward the eyes.
    plane.position.set(0.0, 0.08, 0.06);
    plane.rotation.set(-Math.PI / 3, 0, 0);
    this.panel = plane;
    this.lines = []; // status lines then toasts, as last drawn
  }

  attachTo(grip) { grip.add(this.panel); }

  /** lines: [[text, colour]]; toasts: [{text, kind}] (newest last), drawn under a rule. */
  draw(lines, toasts = []) {
    const g = this.canvas.getContext("2d");
    g.clearRect(0, 0, W, H);
    g.fillStyle = "rgba(12, 14, 20, 0.85)";
    g.fillRect(0, 0, W, H);
    g.font = `24px ${FONT}`;
    let y = 32;
    for (const [text, colour] of lines) {
      g.fillStyle = colour || "#e8ecf2";
      g.fillText(text, 14, y, W - 28);
      y += 30;
    }
    const drawn = lines.map((l) => l[0]);
    if (toasts.length) {
      g.fillStyle = "#445066"; g.fillRect(14, y - 18, W - 28, 2);
      y += 12;
      g.font = `22px ${FONT}`;
      for (const t of [...toasts].reverse()) { // newest on top
        for (const part of wrap(g, t.text, W - 28)) {
          if (y > H - 8) break;
          g.fillStyle = t.kind === "error" ? "#ffb0a0" : "#b8d8ff";
          g.fillText(part, 14, y);
          y += 26;
        }
        drawn.push(t.text);
        y += 4;
      }
    }
    this.texture.needsUpdate = true;
    this.lines = drawn;
  }
}

const BW = 1024, BH = 200;

export class HeadBanner {
  /** `element`: the page's own banner, shown instead outside an immersive session. */
  constructor(element) {
    this.element = element;
    this.canvas = document.createElement("canvas");
    this.canvas.width = BW; this.canvas.height = BH;
    const { texture, plane } = textPanel(this.canvas, 0.44, 0.44 * BH / BW);
    this.texture = texture;
    // Half a metre ahead, a little above the line of sight: in view wherever the head turns.
    plane.position.set(0, 0.07, -0.5);
    plane.visible = false;
    this.plane = plane;
    this.text = ""; // title and detail as last shown ("" when nothing stops the robot)
  }

  attachTo(camera) { camera.add(this.plane); }

  /** banner: {title, detail, level: "stop" | "warn"} or null; inXr: draw in the world. */
  show(banner, inXr) {
    const text = banner ? `${banner.title}: ${banner.detail}` : "";
    this.plane.visible = !!banner && inXr;
    this.element.hidden = !banner;
    if (text === this.text) return;
    this.text = text;
    this.element.textContent = text;
    this.element.classList.toggle("stop", !!banner && banner.level === "stop");
    if (!banner) return;
    const g = this.canvas.getContext("2d");
    g.clearRect(0, 0, BW, BH);
    g.fillStyle = banner.level === "stop" ? "rgba(150, 20, 16, 0.92)" : "rgba(150, 100, 10, 0.92)";
    g.fillRect(0, 0, BW, BH);
    g.fillStyle = "#ffffff";
    g.font = `bold 56px ${FONT}`;
    g.fillText(banner.title, 24, 68, BW - 48);
    g.font = `34px ${FONT}`;
    wrap(g, banner.detail, BW - 48).slice(0, 3).forEach((line, i) => g.fillText(line, 24, 118 + 40 * i));
    this.texture.needsUpdate = true;
  }
}
