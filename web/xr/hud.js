// The wrist panel: telemetry drawn into a canvas that is a texture on a plane on the left
// controller inside XR, and the same canvas as a corner overlay on a flat page.
import * as THREE from "three";

const W = 512, H = 320;

export class Hud {
  constructor(overlayParent) {
    this.canvas = document.createElement("canvas");
    this.canvas.width = W; this.canvas.height = H;
    this.canvas.id = "hud";
    overlayParent.appendChild(this.canvas);
    this.texture = new THREE.CanvasTexture(this.canvas);
    this.texture.colorSpace = THREE.SRGBColorSpace;
    const plane = new THREE.Mesh(new THREE.PlaneGeometry(0.16, 0.1),
      new THREE.MeshBasicMaterial({ map: this.texture, transparent: true, depthTest: false }));
    plane.renderOrder = 10;
    // Above the left wrist, tilted toward the eyes.
    plane.position.set(0.0, 0.07, 0.06);
    plane.rotation.set(-Math.PI / 3, 0, 0);
    this.panel = plane;
    this.lines = []; // the text last drawn (tests read it)
  }

  attachTo(grip) { grip.add(this.panel); }

  draw(lines) {
    const g = this.canvas.getContext("2d");
    g.clearRect(0, 0, W, H);
    g.fillStyle = "rgba(12, 14, 20, 0.82)";
    g.fillRect(0, 0, W, H);
    g.font = "26px DejaVu Sans, sans-serif";
    let y = 34;
    for (const [text, colour] of lines) {
      g.fillStyle = colour || "#e8ecf2";
      g.fillText(text, 16, y);
      y += 32;
    }
    this.texture.needsUpdate = true;
    this.lines = lines.map((l) => l[0]);
  }
}
