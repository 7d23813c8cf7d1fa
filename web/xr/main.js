// Reality Fusion in a headset browser: the facility's splats (Spark), the live fused points, the
// Burger twin, goals and trail in three.js; "Enter VR" starts an immersive-vr session (and
// "Enter AR" immersive-ar where the headset has passthrough) driven by the Touch controllers
// (controls.js); a flat page with mouse/touch orbit outside XR.
import * as THREE from "three";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";
import { SparkRenderer } from "@sparkjsdev/spark";
import { XrControls } from "./controls.js";
import { makeWorldRoot, rigYaw, toThree, toWorld } from "./frames.js";
import { HeadBanner, Hud } from "./hud.js";
import { LivePoints } from "./live_points.js";
import { statusLines, stopBanner, studyLine, Toasts } from "./reasons.js";
import { loadScene } from "./scene.js";
import { Teleop } from "./teleop.js";
import { Twin } from "./twin.js";

const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
const token = params.get("token") || sessionStorage.getItem("rf-token") || "";
// Several robots: /xr/?robot=NAME drives that robot (its own teleop socket, lease, e-stop and
// goals); without it the server's default robot. The other robots' twins are drawn in their colour.
const robot = params.get("robot") || "";
const robotApi = (path) => "/api/v1/" + (robot ? "robots/" + encodeURIComponent(robot) + "/" : "") + path;
const xr = {
  state: null, mode: "exo", session: null, sessionMode: null, scene: { status: "loading", error: null, count: 0 },
  live: { messages: 0, points: 0, bytes: 0, ingestMs: [], inflateMs: [], lastSeq: null, skipped: 0, error: null, stamp_s: null },
  frames: 0, xrFrames: 0, goals: null, errors: [], toasts: new Toasts(), support: {},
  localLayers: {}, // this page's own layer switches (setLayer); the server's `state.layers` also apply
};
window.rfxr = xr; // for tests and the curious

function status(text, isError) {
  const el = $("status");
  el.textContent = text; el.hidden = !text; el.classList.toggle("error", !!isError);
}
/** A message for the wrist panel's toasts (inside XR) and the page's toast line (outside). */
function toast(text, kind = "error") {
  if (kind === "error") xr.errors.push(text);
  xr.toasts.push(text, kind);
  const el = $("toast"); el.textContent = text; el.hidden = false; el.classList.toggle("error", kind === "error");
  clearTimeout(toast.t); toast.t = setTimeout(() => { el.hidden = true; }, 6000);
}

async function getJson(path) {
  const headers = token ? { Authorization: "Bearer " + token } : {};
  const res = await fetch(path, { headers });
  if (!res.ok) throw new Error(`${path}: ${res.status}`);
  return res.json();
}

/** PUT /api/v1/xr/mode (the study's camera lock is enforced there): null when allowed, else the reason.
 *  A server without the route (404) has no lock beyond the telemetry's `camera_lock`. */
async function askMode(mode) {
  const headers = { "Content-Type": "application/json" };
  if (token) headers.Authorization = "Bearer " + token;
  let res;
  try {
    res = await fetch("/api/v1/xr/mode", { method: "PUT", headers, body: JSON.stringify({ mode: mode === "ego" ? "follow" : "free" }) });
  } catch (e) { return "mode switch failed: " + e.message; }
  if (res.ok || res.status === 404) return null;
  let detail = res.statusText;
  try { detail = (await res.json()).detail; } catch (e) { /* keep the status text */ }
  return `camera stays ${xr.mode === "ego" ? "egocentric" : "exocentric"}: ${detail}`;
}

/** The study's locked camera from the telemetry as this page's mode ("ego" | "exo"), or null. */
function lockedMode(s) {
  const lock = s && s.camera_lock;
  return lock === "follow" ? "ego" : lock === "free" ? "exo" : null;
}

async function main() {
  const config = await getJson("/api/v1/xr/config");
  if (robot) {
    const served = (await getJson("/api/v1/robots")).robots.map((r) => r.name);
    if (!served.includes(robot)) throw new Error(`no robot named "${robot}" here (robots: ${served.join(", ")})`);
  }
  const twinModel = await getJson("/api/v1/robot/twin.json");

  // alpha: in immersive-ar the clear colour must let the passthrough show.
  const renderer = new THREE.WebGLRenderer({ antialias: false, alpha: true });
  renderer.setPixelRatio(Math.min(devicePixelRatio, 2));
  renderer.setSize(innerWidth, innerHeight);
  renderer.setClearColor(0x0c0d10);
  renderer.xr.enabled = true;
  renderer.xr.setReferenceSpaceType("local"); // the head starts at the rig's origin
  $("view").appendChild(renderer.domElement);

  const scene = new THREE.Scene();
  scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 2.2));
  // The per-frame splat budget (Spark's LoD; only scenes above lod_above_gaussians have a tree):
  // the flat page's until a session starts, then the headset's with foveation (applyBudget).
  const lodConfig = config.lod;
  const spark = new SparkRenderer({ renderer, lodSplatCount: lodConfig.splat_budget_flat });
  scene.add(spark);
  const world = makeWorldRoot();
  scene.add(world);

  const rig = new THREE.Group(); // the operator in three.js coordinates; the XR head pose is relative to it
  rig.name = "rig";
  scene.add(rig);
  const camera = new THREE.PerspectiveCamera(60, innerWidth / innerHeight, 0.02, 200);
  rig.add(camera);
  const orbit = new OrbitControls(camera, renderer.domElement);

  const twin = new Twin(world, twinModel);
  const otherTwins = new Map(); // robot name → Twin (tinted), from the telemetry's `robots`
  xr.otherTwins = otherTwins;
  const live = new LivePoints(world, config.point_budget, xr.live);
  const controls = new XrControls(config.follow);
  const hud = new Hud($("hud-box"));
  const headBanner = new HeadBanner($("banner"));
  headBanner.attachTo(camera); // three.js moves the camera's children with the XR head
  const trail = makeTrail(world);
  const goals = new THREE.Group(); goals.name = "goals"; world.add(goals);
  const layers = { splats: null, live: live.points, twin: twin.root, goals, trail: trail.line };

  const teleop = new Teleop(token, robotApi, {
    state: (s) => { xr.state = s; },
    refusal: (text) => toast(text),
    // A trigger held through a dropped connection must be let go before driving resumes.
    linkLost: (wasDriving) => { controls.disarm(); if (wasDriving) toast("stopped: connection to the server lost"); },
    resetReply: (m) => {
      if (m.ok) toast("e-stop reset: release the trigger, then press it to drive", "info");
      else toast("e-stop reset refused: " + m.error);
    },
  });
  xr.teleop = teleop; xr.controls = controls; xr.orbit = orbit; xr.livePoints = live; xr.hud = hud; xr.headBanner = headBanner;
  xr.rig = rig; xr.camera = camera; xr.renderer = renderer; xr.spark = spark;
  xr.setLayer = (name, visible) => { xr.localLayers[name] = visible; };
  /** Which layers are drawn now: {name: bool} (a layer not loaded yet is not drawn). */
  xr.shown = () => Object.fromEntries(Object.entries(layers).map(([name, object]) => [name, !!object && object.visible]));
  /** The viewer's eye in world coordinates [x_m, y_m, z_m] (the XR head inside a session). */
  xr.headWorld = () => toWorld((xr.session ? renderer.xr.getCamera() : camera).getWorldPosition(new THREE.Vector3()));

  /** Each layer shows when neither this page nor the server's view state (the console's toggles,
   *  the study's condition) hides it. */
  function applyLayers() {
    const server = (xr.state && xr.state.layers) || {};
    for (const [name, object] of Object.entries(layers)) {
      if (object) object.visible = xr.localLayers[name] !== false && server[name] !== false;
    }
    if (xr.state && typeof xr.state.point_size_m === "number") live.material.size = xr.state.point_size_m;
  }

  for (const index of [0, 1]) {
    const grip = renderer.xr.getControllerGrip(index);
    rig.add(grip);
    grip.addEventListener("connected", (e) => { if (e.data.handedness === "left") hud.attachTo(grip); });
  }

  if (config.scene) {
    loadScene(world, (msg) => status("scene: " + msg), lodConfig).then(({ mesh, count, lod }) => {
      layers.splats = mesh; xr.scene = { status: "loaded", error: null, count, lod };
      status("");
    }).catch((e) => { xr.scene = { status: "error", error: e.message, count: 0 }; status(e.message, true); toast(e.message); });
  } else {
    xr.scene = { status: "none", error: "this server has no 3DGS scene", count: 0 };
    status("this server has no 3DGS scene: live points and twin only", true);
  }

  /** The LoD budget for where the page is drawn: inside VR the headset's, foveated (full detail in
   *  the central cone, coarser toward its edge and behind); on a flat page the desktop's, unfoveated. */
  function applyBudget(inXr) {
    spark.lodSplatCount = inXr ? lodConfig.splat_budget_vr : lodConfig.splat_budget_flat;
    spark.coneFov0 = inXr ? lodConfig.cone_fov0_deg : 0;
    spark.coneFov = inXr ? lodConfig.cone_fov_deg : 0;
    spark.coneFoveate = lodConfig.cone_foveate;
    spark.behindFoveate = inXr ? lodConfig.behind_foveate : 1.0;
  }
  applyBudget(false);
  /** Splats Spark drew in the last frame: a LoD scene's current selection (0 until its tree is
   *  built and first traversed), else the whole scene while it is shown. */
  xr.splatsDrawn = () => {
    if (!layers.splats || !layers.splats.visible) return 0;
    if (!xr.scene.lod) return xr.scene.count;
    let n = 0;
    for (const instance of spark.lodInstances.values()) n += instance.numSplats;
    return n;
  };

  function showMode(mode) {
    xr.mode = controls.mode = mode;
    twin.setCut(mode === "ego");
    $("mode").textContent = mode === "ego" ? "Egocentric" : "Exocentric";
    orbit.enabled = mode === "exo" && !xr.session;
    if (mode === "exo" && xr.session) {
      // Stay where the ride left you, raised from the twin's 0.35 m to about standing eye height.
      rig.position.y = Math.max(rig.position.y, 1.2);
    }
  }
  /** The user's switch: asked of the server first (a study condition may lock the camera). */
  async function setMode(mode) {
    if (mode === xr.mode) return true;
    const locked = lockedMode(xr.state);
    const refusal = locked && locked !== mode
      ? `camera locked to ${xr.state.camera_lock} by the study's condition` : await askMode(mode);
    if (refusal) { controls.mode = xr.mode; toast(refusal); return false; }
    showMode(mode);
    return true;
  }
  xr.setMode = setMode;
  $("mode").addEventListener("click", () => setMode(xr.mode === "ego" ? "exo" : "ego"));

  function stopDriving(why) {
    controls.disarm();
    if (teleop.driving && why) toast("stopped: " + why);
    teleop.stop();
  }
  document.addEventListener("visibilitychange", () => { if (document.hidden) stopDriving("page hidden"); });
  addEventListener("pagehide", () => stopDriving("page closed"));
  // Failures after the page started (a bad message, a failed request) reach the wrist panel too.
  addEventListener("error", (e) => toast("page error: " + e.message));
  addEventListener("unhandledrejection", (e) => toast("page error: " + (e.reason && e.reason.message ? e.reason.message : e.reason)));

  async function startSession(mode) {
    const session = await navigator.xr.requestSession(mode, { optionalFeatures: ["local-floor", "hand-tracking"] });
    xr.session = session; xr.sessionMode = mode;
    xr.ending = false;
    renderer.setClearAlpha(mode === "immersive-ar" ? 0 : 1);
    session.addEventListener("visibilitychange", () => { if (session.visibilityState !== "visible") stopDriving("headset " + session.visibilityState); });
    session.addEventListener("end", () => {
      stopDriving("XR session ended");
      if (!xr.ending) toast("the XR session ended (the headset or browser closed it)", "info");
      xr.session = null; xr.sessionMode = null;
      renderer.setClearAlpha(1);
      rig.position.set(0, 0, 0); rig.rotation.set(0, 0, 0);
      camera.position.copy(xr.flatCamera.position); camera.quaternion.copy(xr.flatCamera.quaternion);
      applyBudget(false);
      showMode(xr.mode);
      showSupport();
    });
    // Start where the flat view's camera is, level, at its heading.
    xr.flatCamera = { position: camera.position.clone(), quaternion: camera.quaternion.clone() };
    const e = new THREE.Euler().setFromQuaternion(camera.quaternion, "YXZ");
    rig.position.copy(camera.position); rig.rotation.set(0, e.y, 0);
    camera.position.set(0, 0, 0); camera.quaternion.identity();
    await renderer.xr.setSession(session);
    applyBudget(true);
    showMode(xr.mode);
    showSupport();
  }
  xr.startSession = startSession;
  xr.endSession = () => { if (xr.session) { xr.ending = true; xr.session.end(); } };

  // Enter VR / Enter AR only where the browser says the session is supported; the reason otherwise.
  function showSupport() {
    for (const [id, mode] of [["enter-vr", "immersive-vr"], ["enter-ar", "immersive-ar"]]) {
      const b = $(id);
      b.hidden = !xr.support[mode];
      b.textContent = xr.session && xr.sessionMode === mode ? "Exit " + mode.slice(10).toUpperCase() : "Enter " + mode.slice(10).toUpperCase();
    }
    const why = [];
    if (!window.isSecureContext) why.push("WebXR needs a secure context: serve with `rf serve --tls` (https) or open it as localhost (adb reverse)");
    else if (!navigator.xr) why.push("this browser has no WebXR: open the page in the headset's browser");
    else {
      if (xr.support["immersive-vr"] === false) why.push(`VR: ${xr.supportReason["immersive-vr"] || "this browser has WebXR but no headset to present to (is one connected?)"}`);
      if (xr.support["immersive-ar"] === false && xr.support["immersive-vr"]) why.push("AR: this headset has no passthrough session");
    }
    const el = $("no-xr");
    el.textContent = why.join(" · ");
    el.hidden = !why.length;
  }
  xr.supportReason = {};
  for (const [id, mode] of [["enter-vr", "immersive-vr"], ["enter-ar", "immersive-ar"]]) {
    $(id).onclick = () => {
      if (xr.session) { xr.endSession(); return; }
      startSession(mode).catch((err) => {
        const text = `${mode} failed: ${err.message}`;
        status(text, true); toast(text);
      });
    };
    if (!navigator.xr) { xr.support[mode] = false; continue; }
    navigator.xr.isSessionSupported(mode).then((ok) => { xr.support[mode] = !!ok; showSupport(); })
      .catch((err) => { xr.support[mode] = false; xr.supportReason[mode] = err.message; showSupport(); });
  }
  showSupport();

  // The flat view starts behind the robot's start, looking over it.
  placeFlatCamera(camera, orbit, null);
  function fitWindow() {
    if (renderer.xr.isPresenting) return; // the XR framebuffer has the headset's size (three.js warns)
    camera.aspect = innerWidth / innerHeight; camera.updateProjectionMatrix(); renderer.setSize(innerWidth, innerHeight);
  }
  addEventListener("resize", fitWindow);
  renderer.xr.addEventListener("sessionend", fitWindow); // after three.js has stopped presenting
  setInterval(() => getJson(robotApi("goals")).then((g) => { xr.goals = g; showGoals(goals, g); }).catch(() => {}), 2000);

  const clock = new THREE.Clock();
  let hudDue = 0, placed = false;
  xr.frameMs = []; // the page's JavaScript time per frame (the loop through render's return), last 120
  renderer.setAnimationLoop(() => {
    const dt = Math.min(clock.getDelta(), 0.1);
    const now = performance.now();
    const s = xr.state;
    const pose = s && s.pose_world;
    twin.update(pose, dt);
    updateOtherTwins(s, dt);
    if (pose && !placed && !xr.session) { placeFlatCamera(camera, orbit, pose); placed = true; }
    if (pose) trail.add(pose);
    applyLayers();
    const locked = lockedMode(s);
    if (locked && locked !== xr.mode) showMode(locked); // the study's condition decides
    if (xr.session) {
      const head = renderer.xr.getCamera().getWorldPosition(new THREE.Vector3());
      const visible = xr.session.visibilityState === "visible" && !document.hidden;
      const r = controls.update(xr.session, visible, dt, rig, head, !!(s && s.estop), now);
      if (r.toggled) { const want = controls.mode; controls.mode = xr.mode; setMode(want); }
      if (r.estop) { toast("E-STOP latched (both grips)"); teleop.estop("XR e-stop: both grips", token); }
      if (r.resetEstop) { teleop.resetEstop(); toast("e-stop reset sent", "info"); }
      teleop.sample(r.drive); // the worker sends it at its own steady rate
      if (xr.mode === "ego" && twin.pose) controls.placeEgo(rig, twin.pose);
      xr.xrFrames += 1;
    } else {
      teleop.sample(null); // the flat page watches; driving is the console's or the headset's
      if (xr.mode === "ego" && twin.pose) {
        controls.placeEgo(camera, twin.pose);
      } else orbit.update();
    }
    headBanner.show(stopBanner(bannerView(now), now), !!xr.session);
    renderer.render(scene, camera);
    xr.frames += 1;
    xr.frameMs.push(performance.now() - now);
    if (xr.frameMs.length > 120) xr.frameMs.shift();
    if (now > hudDue) { hud.draw(statusLines(hudView()), xr.toasts.current(now)); hudDue = now + 250; }
  });

  /** The robots this page does not drive, each at its telemetry pose in its colour. */
  function updateOtherTwins(s, dt) {
    for (const r of (s && s.robots) || []) {
      if (r.name === drivenRobot(s)) continue;
      let other = otherTwins.get(r.name);
      if (!other) { other = new Twin(world, twinModel, { name: "twin-" + r.name, tintRgb: r.colour }); otherTwins.set(r.name, other); }
      other.update(r.pose_world, dt);
    }
  }

  function bannerView(now) {
    const trigger = xr.session ? controls.last.trigger > 0.5 : false;
    const reset = controls.resetProgress(now);
    return {
      state: xr.state, online: teleop.online, leaseMine: teleop.leaseMine, triggerHeld: trigger,
      refusal: teleop.refusal, armed: controls.armed, inputAgeMs: teleop.inputAgeMs,
      resetStep: reset.step, resetHeldMs: reset.heldMs,
    };
  }

  function hudView() {
    const g = xr.goals;
    let goal = "—";
    if (g && g.active_route) {
      goal = g.next_index === null ? `${g.active_route}: done` : `${g.active_route}: T${g.next_index + 1} next`;
      if (g.started_s) goal += ` (${((g.finished_s || Date.now() / 1000) - g.started_s).toFixed(0)} s)`;
    }
    return {
      state: xr.state, online: teleop.online, mode: xr.mode, cameraLock: lockedMode(xr.state),
      leaseMine: teleop.leaseMine, triggerHeld: controls.last.trigger > 0.5, driving: teleop.driving,
      goal, study: studyLine(xr.state && xr.state.study),
      robot: xr.state && xr.state.robots && xr.state.robots.length > 1 ? drivenRobot(xr.state) : null,
    };
  }
}

/** The name of the robot this page drives: the URL's, else the fleet's default. */
function drivenRobot(s) {
  if (robot) return robot;
  const d = ((s && s.robots) || []).find((r) => r.default);
  return d ? d.name : null;
}

function placeFlatCamera(camera, orbit, pose) {
  const p = pose || { x_m: 0, y_m: 0, yaw_rad: 0 };
  const c = Math.cos(p.yaw_rad), s = Math.sin(p.yaw_rad);
  camera.position.copy(toThree(p.x_m - 0.3 * c, p.y_m - 0.3 * s, 1.0));
  orbit.target.copy(toThree(p.x_m + 1.2 * c, p.y_m + 1.2 * s, 0.0));
  camera.rotation.set(0, rigYaw(p.yaw_rad), 0);
  orbit.update();
}

function makeTrail(world) {
  const max = 4000, positions = new Float32Array(3 * max);
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(positions, 3));
  geometry.setDrawRange(0, 0);
  const line = new THREE.Line(geometry, new THREE.LineBasicMaterial({ color: 0xffb020 }));
  line.frustumCulled = false; line.name = "trail";
  world.add(line);
  let n = 0, last = null;
  return {
    line,
    add(pose) {
      if (last && Math.hypot(pose.x_m - last[0], pose.y_m - last[1]) < 0.02) return;
      if (n === max) { positions.copyWithin(0, 3); n -= 1; }
      positions.set([pose.x_m, pose.y_m, 0.005], 3 * n); n += 1; last = [pose.x_m, pose.y_m];
      geometry.attributes.position.needsUpdate = true; geometry.setDrawRange(0, n);
    },
  };
}

function showGoals(group, g) {
  const route = g.active_route ? g.routes[g.active_route] : null;
  const key = JSON.stringify([route, g.next_index]);
  if (group.userData.key === key) return;
  group.userData.key = key;
  group.clear();
  if (!route) return;
  route.forEach(([x, y], i) => {
    const next = i === g.next_index, done = g.next_index === null || i < g.next_index;
    const marker = new THREE.Mesh(new THREE.CylinderGeometry(0.05, 0.05, 0.3, 20),
      new THREE.MeshLambertMaterial({ color: next ? 0x30d070 : done ? 0x607080 : 0xe0c040, transparent: true, opacity: 0.8 }));
    marker.rotation.x = Math.PI / 2; // three's cylinder runs along its y: stand it on world z
    marker.position.set(x, y, 0.15);
    group.add(marker);
  });
}

main().catch((e) => { status("XR page failed: " + e.message, true); xr.errors.push(e.message); });
