// The Burger twin from /api/v1/robot/twin.json (rf/robot/burger_model.py: one model for viser,
// the headless renderer and this page), whole or cut in half, at the telemetry pose.
import * as THREE from "three";

function meshGroup(parts, tintRgb) {
  const group = new THREE.Group();
  for (const part of parts) {
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute("position", new THREE.Float32BufferAttribute(part.vertices_m, 3));
    geometry.setIndex(part.faces);
    geometry.computeVertexNormals();
    const [r, g, b] = part.rgb;
    const color = new THREE.Color(r / 255, g / 255, b / 255);
    if (tintRgb) color.lerp(new THREE.Color(tintRgb[0] / 255, tintRgb[1] / 255, tintRgb[2] / 255), 0.6); // another robot: its colour
    const material = new THREE.MeshLambertMaterial({ color, flatShading: true, side: THREE.DoubleSide });
    const mesh = new THREE.Mesh(geometry, material);
    mesh.name = part.name;
    group.add(mesh);
  }
  return group;
}

export class Twin {
  /** options: {name, tintRgb}: another robot's twin (named "twin-NAME", tinted with its colour). */
  constructor(parent, model, { name = "twin", tintRgb = null } = {}) {
    this.root = new THREE.Group(); // base_footprint in the world frame
    this.root.name = name;
    this.full = meshGroup(model.full, tintRgb);
    this.cut = meshGroup(model.cut, tintRgb);
    this.root.add(this.full, this.cut);
    this.setCut(false);
    this.root.visible = false; // until a pose arrives
    parent.add(this.root);
    this.pose = null; // {x_m, y_m, yaw_rad}, smoothed
  }

  setCut(cut) { this.full.visible = !cut; this.cut.visible = cut; }

  /** Ease toward the telemetry pose (it arrives at the state rate, the page draws at the display rate). */
  update(target, dt_s) {
    if (!target) return;
    if (!this.pose) this.pose = { ...target };
    const a = 1 - Math.exp(-dt_s / 0.05);
    const dyaw = Math.atan2(Math.sin(target.yaw_rad - this.pose.yaw_rad), Math.cos(target.yaw_rad - this.pose.yaw_rad));
    this.pose.x_m += a * (target.x_m - this.pose.x_m);
    this.pose.y_m += a * (target.y_m - this.pose.y_m);
    this.pose.yaw_rad += a * dyaw;
    this.root.position.set(this.pose.x_m, this.pose.y_m, 0);
    this.root.rotation.set(0, 0, this.pose.yaw_rad);
    this.root.visible = true;
  }
}
