// The one place where the world frame (REP-103: x forward, y left, z up, metres) meets three.js
// (y up). Everything in the world (splats, live points, twin, goals, trail) is a child of
// `worldRoot`, whose rotation maps world z to three's y; the camera rig is outside it and is
// placed with `toThree` / `rigYaw`.
import * as THREE from "three";

export function makeWorldRoot() {
  const root = new THREE.Group();
  root.name = "world";
  root.rotation.x = -Math.PI / 2; // (x, y, z)_world → (x, z, −y)_three
  return root;
}

/** A world point (metres) in three.js coordinates. */
export function toThree(x_m, y_m, z_m) {
  return new THREE.Vector3(x_m, z_m, -y_m);
}

/** A three.js point back in world coordinates: [x_m, y_m, z_m]. */
export function toWorld(v) {
  return [v.x, -v.z, v.y];
}

/** three.js rotation about +y for a camera (looking down its −z) to look along world yaw ψ. */
export function rigYaw(yaw_rad) {
  return yaw_rad - Math.PI / 2;
}

/** The world yaw a camera's rig rotation.y looks along (inverse of rigYaw). */
export function yawOfRig(rotation_y) {
  return rotation_y + Math.PI / 2;
}
