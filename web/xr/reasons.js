// What the headset user is told, in words: the wrist panel's status lines and toasts, and the
// head-locked banner for whatever is stopping the robot (or refusing this headset's input) with
// how to clear it. Pure functions of the telemetry (`state`, server/models.py State), the teleop
// client's view (lease, last refusal) and the controllers; hud.js draws them.

/** How the e-stop is reset from the headset (controls.js's two-step gesture). */
export const ESTOP_RESET_HINT = "to reset: hold B 2 s, then press A";

// The arbiter's command_reason (rf/robot/arbiter.py `_target`) as the operator reads it.
const COMMAND_REASONS = {
  drive: "driving", idle: "idle", deadman: "deadman released", stale: "input stale (watchdog)",
  "no-lease": "no drive lease", estop: "e-stop latched", link: "robot link down", fault: "arbiter fault",
};

export function commandReason(reason) { return COMMAND_REASONS[reason] || reason || "—"; }

/** A refusal that is worth a toast again only when it changes or after `REPEAT_MS`. */
const REPEAT_MS = 3000;
const TOAST_MS = 6000;
const MAX_TOASTS = 3;

export class Toasts {
  constructor() { this.items = []; this.all = []; }

  /** kind: "error" (a refusal, a failure) or "info". */
  push(text, kind = "error", now = performance.now()) {
    const same = this.items.find((t) => t.text === text && now - t.at < REPEAT_MS);
    if (same) { same.at = now; return; }
    this.items.push({ text, kind, at: now });
    this.all.push({ text, kind, at: now });
    if (this.all.length > 50) this.all.shift();
    while (this.items.length > MAX_TOASTS) this.items.shift();
  }

  /** The toasts still showing, oldest first. */
  current(now = performance.now()) {
    this.items = this.items.filter((t) => now - t.at < TOAST_MS);
    return this.items;
  }
}

/**
 * What stops the robot (or this headset's driving) right now, as the head-locked banner shows it:
 * {title, detail} or null when nothing does. `view`: {state, online, leaseMine, triggerHeld,
 * refusal: {text, at} | null, armed, resetStep: null | "holding" | "confirm", resetHeldMs}.
 */
export function stopBanner(view, now = performance.now()) {
  const s = view.state;
  if (view.resetStep === "confirm") return { title: "RESET E-STOP?", detail: "press A to confirm (any other button cancels)", level: "warn" };
  if (view.online && !s && view.refusal && /token/.test(view.refusal.text)) {
    // Connected, but a server with a token sends a tokenless page no telemetry and takes only stop.
    return { title: "TOKEN REQUIRED", detail: `${view.refusal.text}: open the headset link rf serve printed (/xr/?token=…)`, level: "stop" };
  }
  if (!view.online || !s) return { title: "NO CONNECTION TO THE SERVER", detail: "the robot is stopped; reconnecting…", level: "stop" };
  if (s.estop) {
    const holding = view.resetStep === "holding" ? ` (${(view.resetHeldMs / 1000).toFixed(1)} / 2 s)` : "";
    return { title: "E-STOP LATCHED", detail: `${s.estop_reason || "no reason given"}: ${ESTOP_RESET_HINT}${holding}`, level: "stop" };
  }
  if (s.link_state !== "connected") {
    return { title: `ROBOT LINK ${String(s.link_state).toUpperCase()}`, detail: `${s.link_detail || "no detail"}: the robot is stopped`, level: "stop" };
  }
  const recent = view.refusal && now - view.refusal.at < 1500;
  if (view.triggerHeld && recent) return { title: "INPUT REFUSED", detail: view.refusal.text, level: "stop" };
  if (view.triggerHeld && s.lease_holder && !view.leaseMine) {
    return { title: `LEASE HELD BY ${s.lease_holder}`, detail: "you can watch; driving waits for it to be released", level: "stop" };
  }
  if (view.triggerHeld && !view.armed) return { title: "RELEASE THE TRIGGER", detail: "after a stop, let go and press again to drive", level: "warn" };
  if (view.triggerHeld && view.inputAgeMs !== null && view.inputAgeMs > 250) {
    return { title: "INPUT TOO OLD", detail: `the last controller sample is ${view.inputAgeMs.toFixed(0)} ms old: not driving`, level: "warn" };
  }
  return null;
}

/** The wrist panel's status lines: [[text, colour], ...]. */
export function statusLines(view) {
  const s = view.state;
  const f = (x, d) => (x === null || x === undefined ? "—" : x.toFixed(d));
  const red = "#ff6a5a", green = "#7ee08a";
  if (!view.online || !s) return [["server: offline (reconnecting)", red], ["the robot is stopped", red]];
  const lines = [];
  if (view.robot) lines.push([`robot ${view.robot}`, "#9ecbff"]); // several robots: which one this headset drives
  lines.push([`link ${s.link_state}  ·  ${view.mode === "ego" ? "egocentric" : "exocentric"}${view.cameraLock ? " (locked)" : ""}`,
    s.link_state === "connected" ? green : red]);
  lines.push(s.estop ? [`E-STOP: ${s.estop_reason}`, "#ff4a3a"] : ["e-stop clear (both grips to latch)"]);
  const holder = view.leaseMine ? "you" : s.lease_holder || "free";
  const trigger = view.triggerHeld ? (view.driving ? "DRIVING" : "held, not driving") : "released";
  lines.push([`lease ${holder}  ·  trigger ${trigger}`, view.triggerHeld && !view.driving ? red : undefined]);
  lines.push([`cmd ${s.commanded_linear_mps.toFixed(3)} m/s ${s.commanded_angular_rps.toFixed(2)} rad/s · ${commandReason(s.command_reason)}`]);
  lines.push([`meas ${f(s.linear_mps, 3)} m/s ${f(s.angular_rps, 2)} rad/s · battery ${s.battery_v === null ? "—" : s.battery_v.toFixed(2) + " V"}`]);
  lines.push([`frames ${s.frames.age_s === null ? "—" : (s.frames.age_s * 1000).toFixed(0)} ms old · ${f(s.frames.rate_hz, 1)} Hz · goal ${view.goal}`]);
  if (view.study) lines.push([view.study, "#9ecbff"]);
  return lines;
}

/** The study's HUD line from `state.study` (contract 2), or null outside a study. */
export function studyLine(study) {
  if (!study || typeof study !== "object") return null;
  const parts = [`P${study.participant}`, study.condition, study.phase];
  if (study.practice) parts.push("practice");
  if (study.route) {
    const goal = study.goal_index === null || study.goal_index === undefined ? "" : ` goal ${study.goal_index + 1}/${study.goals_total ?? "?"}`;
    parts.push(`route ${study.route}${goal}`);
  }
  return "study: " + parts.filter(Boolean).join(" · ");
}
