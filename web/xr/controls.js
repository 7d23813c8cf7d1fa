// Touch controllers inside an immersive session (XRInputSource.gamepad, "xr-standard" mapping:
// buttons[0] trigger, [1] grip, [4]/[5] X/Y or A/B; axes[2], axes[3] the thumbstick, +y back).
//
// Exocentric: the left stick moves the operator (smooth forward/back along the head's heading,
// snap turns left/right); while the left trigger (deadman) is held it drives the robot instead.
// Egocentric: the rig rides behind and above the twin; the stick drives while the trigger is held.
// X switches the mode. Both grips squeezed together latch the e-stop; a latched e-stop is reset by
// a deliberate two-step gesture on the right controller: hold B for RESET_HOLD_MS, then press A
// within RESET_CONFIRM_MS (anything else cancels). No drive input while the session or the page is
// not visible, and after any stop (a reset included) the trigger must be let go first.
import * as THREE from "three";
import { rigYaw, toThree, yawOfRig } from "./frames.js";

const TRIGGER_ON = 0.5;
const GRIP_ON = 0.8;
const SNAP_ON = 0.7, SNAP_OFF = 0.3;
const SNAP_RAD = Math.PI / 6;
const MOVE_MPS = 1.0;
export const RESET_HOLD_MS = 2000;
export const RESET_CONFIRM_MS = 5000;

function pads(session) {
  const out = {};
  for (const source of session.inputSources) if (source.gamepad && source.handedness) out[source.handedness] = source.gamepad;
  return out;
}

export class XrControls {
  constructor(follow) {
    this.follow = follow; // {back_m, up_m}: rf.render.cameras.FollowCameraConfig
    this.mode = "exo";
    this.armed = false; // the trigger was seen released since the last stop
    this.snapReady = true;
    this.prevModeButton = false;
    this.prevBothGrips = false;
    this.last = { stick: [0, 0], trigger: 0, grips: [0, 0] };
    this.reset = { step: null, since_ms: 0, prevA: false }; // step: null | "holding" | "confirm"
  }

  /** The reset gesture's progress for the banner: {step, heldMs}. */
  resetProgress(now_ms) {
    return { step: this.reset.step, heldMs: this.reset.step === "holding" ? now_ms - this.reset.since_ms : 0 };
  }

  disarm() { this.armed = false; }

  /** Egocentric rig pose for a robot pose (three.js coordinates). */
  placeEgo(rig, pose) {
    const c = Math.cos(pose.yaw_rad), s = Math.sin(pose.yaw_rad);
    rig.position.copy(toThree(pose.x_m - this.follow.back_m * c, pose.y_m - this.follow.back_m * s, this.follow.up_m));
    rig.rotation.set(0, rigYaw(pose.yaw_rad), 0);
  }

  /** One frame: returns {drive: {linear, angular} | null, estop, toggled, resetEstop: bool}.
   *  estopLatched: the telemetry's e-stop (the reset gesture only runs while it is latched). */
  update(session, visible, dt_s, rig, headWorld, estopLatched = false, now_ms = performance.now()) {
    const p = pads(session);
    const left = p.left;
    const result = { drive: null, estop: false, toggled: false, resetEstop: false };
    result.resetEstop = this.resetGesture(p.right, left, estopLatched && visible, now_ms);
    if (result.resetEstop) this.armed = false; // no motion after a reset until the trigger is pressed again
    if (!left) { this.armed = false; return result; }
    const stickX = left.axes[2] || 0, stickY = left.axes[3] || 0;
    const trigger = left.buttons[0] ? left.buttons[0].value : 0;
    const grips = [left.buttons[1] ? left.buttons[1].value : 0, p.right && p.right.buttons[1] ? p.right.buttons[1].value : 0];
    this.last = { stick: [stickX, stickY], trigger, grips };

    const bothGrips = grips[0] > GRIP_ON && grips[1] > GRIP_ON;
    if (bothGrips && !this.prevBothGrips) result.estop = true;
    this.prevBothGrips = bothGrips;

    const modeButton = !!(left.buttons[4] && left.buttons[4].pressed);
    if (modeButton && !this.prevModeButton) { this.mode = this.mode === "exo" ? "ego" : "exo"; result.toggled = true; }
    this.prevModeButton = modeButton;

    const held = trigger > TRIGGER_ON;
    if (!held) this.armed = true;
    if (!visible) { this.armed = false; return result; }
    if (held && this.armed && !bothGrips) {
      result.drive = { linear: -stickY, angular: -stickX };
      return result;
    }
    if (this.mode === "exo" && !held) this.locomote(rig, headWorld, stickX, stickY, dt_s);
    return result;
  }

  /** Hold B for RESET_HOLD_MS, then press A (a fresh press) within RESET_CONFIRM_MS: true on that
   *  press. A new press of any other button (trigger, grip, X) while it waits for A cancels. */
  resetGesture(right, left, enabled, now_ms) {
    const r = this.reset;
    const pressed = (pad, i) => !!(pad && pad.buttons[i] && pad.buttons[i].pressed);
    const a = pressed(right, 4), b = pressed(right, 5);
    const others = [pressed(left, 0), pressed(left, 1), pressed(left, 4), pressed(right, 0), pressed(right, 1)];
    const aEdge = a && !r.prevA;
    const otherEdge = others.some((p, i) => p && !(r.prevOthers || [])[i]);
    r.prevA = a; r.prevOthers = others;
    if (!enabled) { r.step = null; return false; }
    if (r.step === null) {
      if (b && !a) { r.step = "holding"; r.since_ms = now_ms; }
    } else if (r.step === "holding") {
      if (!b || a) r.step = null;
      else if (now_ms - r.since_ms >= RESET_HOLD_MS) { r.step = "confirm"; r.since_ms = now_ms; }
    } else if (r.step === "confirm") {
      if (otherEdge || now_ms - r.since_ms > RESET_CONFIRM_MS) r.step = null;
      else if (aEdge) { r.step = null; return true; }
    }
    return false;
  }

  locomote(rig, head, stickX, stickY, dt_s) {
    // Smooth: along the head's horizontal heading. Snap: about the head, so it stays where it is.
    const heading = yawOfRig(rig.rotation.y);
    if (Math.abs(stickY) > 0.1) {
      const forward = -stickY * MOVE_MPS * dt_s;
      rig.position.add(toThree(forward * Math.cos(heading), forward * Math.sin(heading), 0));
    }
    if (Math.abs(stickX) > SNAP_ON && this.snapReady) {
      const turn = -Math.sign(stickX) * SNAP_RAD;
      const pivot = head.clone();
      rig.position.sub(pivot).applyAxisAngle(new THREE.Vector3(0, 1, 0), turn).add(pivot);
      rig.rotation.y += turn;
      this.snapReady = false;
    } else if (Math.abs(stickX) < SNAP_OFF) this.snapReady = true;
  }
}
