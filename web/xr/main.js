// Reality Fusion in a headset browser: the facility's splats (Spark), the live fused points, the
// Burger twin, goals and trail in three.js; "Enter VR" starts an immersive-vr session (and
// "Enter AR" immersive-ar where the headset has passthrough) driven by the Touch controllers
// (controls.js); a flat page with mouse/touch orbit outside XR.
import * as THREE from "three";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";
import { SparkRenderer } from "@sparkjsdev/spark";
import { XrControls } from "./controls.js";
import { makeWorldRoot, rigYaw, toThree, toWorld } from "./frames.js";
import { Hud } from "./hud.js";
import { LivePoints } from "./live_points.js";
import { loadScene } from "./scene.js";
import { Teleop } from "./teleop.js";
import { Twin } from "./twin.js";

const $ = (id) => document.getElementById(id);
const token = new URLSearchParams(location.search).get("token") || sessionStorage.getItem("rf-token") || "";
const xr = {
  state: null, mode: "exo", session: null, sessionMode: null, scene: { status: "loading", error: null, count: 0 },
  live: { messages: 0, points: 0, bytes: 0, ingestMs: [], inflateMs: [], lastSeq: null, skipped: 0, error: null, stamp_s: null },
  frames: 0, xrFrames: 0, goals: null, errors: [],
};
window.rfxr = xr; // for tests and the curious

function status(text, isError) {
  const el = $("status");
  el.textContent = text; el.hidden = !text; el.classList.toggle("error", !!isError);
}
function banner(text) {
  xr.errors.push(text);
  const el = $("banner"); el.textContent = text; el.hidden = false;
  clearTimeout(banner.t); banner.t = setTimeout(() => { el.hidden = true; }, 4000);
}

async function getJson(path) {
  const res = await fetch(path);
  if (!res.ok) throw new Error(`${path}: ${res.status}`);
  return res.json();
}

async function main() {
  const config = await getJson("/api/v1/xr/config");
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
  const spark = new SparkRenderer({ renderer });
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
  const live = new LivePoints(world, config.point_budget, xr.live);
  const controls = new XrControls(config.follow);
  const hud = new Hud($("hud-box"));
  const trail = makeTrail(world);
  const goals = new THREE.Group(); goals.name = "goals"; world.add(goals);
  const layers = { splats: null, live: live.points, twin: twin.root, goals, trail: trail.line };

  // A trigger held through a dropped connection must be let go before driving resumes.
  const teleop = new Teleop(token, (s) => { xr.state = s; }, banner, () => stopDriving("connection lost"));
  xr.teleop = teleop; xr.controls = controls; xr.orbit = orbit; xr.livePoints = live; xr.hud = hud; xr.rig = rig; xr.camera = camera; xr.renderer = renderer;
  xr.setLayer = (name, visible) => { if (layers[name]) layers[name].visible = visible; };
  /** The viewer's eye in world coordinates [x_m, y_m, z_m] (the XR head inside a session). */
  xr.headWorld = () => toWorld((xr.session ? renderer.xr.getCamera() : camera).getWorldPosition(new THREE.Vector3()));

  for (const index of [0, 1]) {
    const grip = renderer.xr.getControllerGrip(index);
    rig.add(grip);
    grip.addEventListener("connected", (e) => { if (e.data.handedness === "left") hud.attachTo(grip); });
  }

  if (config.scene) {
    loadScene(world, (msg) => status("scene: " + msg)).then(({ mesh, count }) => {
      layers.splats = mesh; xr.scene = { status: "loaded", error: null, count };
      status("");
    }).catch((e) => { xr.scene = { status: "error", error: e.message, count: 0 }; status(e.message, true); });
  } else {
    xr.scene = { status: "none", error: "this server has no 3DGS scene", count: 0 };
    status("this server has no 3DGS scene: live points and twin only", true);
  }

  function setMode(mode) {
    xr.mode = controls.mode = mode;
    twin.setCut(mode === "ego");
    $("mode").textContent = mode === "ego" ? "Egocentric" : "Exocentric";
    orbit.enabled = mode === "exo" && !xr.session;
    if (mode === "exo" && xr.session) {
      // Stay where the ride left you, raised from the twin's 0.35 m to about standing eye height.
      rig.position.y = Math.max(rig.position.y, 1.2);
    }
  }
  xr.setMode = setMode;
  $("mode").addEventListener("click", () => setMode(xr.mode === "ego" ? "exo" : "ego"));

  function stopDriving(why) {
    controls.disarm();
    if (teleop.driving && why) banner("stopped: " + why);
    teleop.stop();
  }
  document.addEventListener("visibilitychange", () => { if (document.hidden) stopDriving("page hidden"); });
  addEventListener("pagehide", () => stopDriving("page closed"));

  async function startSession(mode) {
    const session = await navigator.xr.requestSession(mode, { optionalFeatures: ["local-floor", "hand-tracking"] });
    xr.session = session; xr.sessionMode = mode;
    renderer.setClearAlpha(mode === "immersive-ar" ? 0 : 1);
    session.addEventListener("visibilitychange", () => { if (session.visibilityState !== "visible") stopDriving("headset " + session.visibilityState); });
    session.addEventListener("end", () => {
      stopDriving("XR session ended");
      xr.session = null; xr.sessionMode = null;
      renderer.setClearAlpha(1);
      rig.position.set(0, 0, 0); rig.rotation.set(0, 0, 0);
      camera.position.copy(xr.flatCamera.position); camera.quaternion.copy(xr.flatCamera.quaternion);
      setMode(xr.mode);
    });
    // Start where the flat view's camera is, level, at its heading.
    xr.flatCamera = { position: camera.position.clone(), quaternion: camera.quaternion.clone() };
    const e = new THREE.Euler().setFromQuaternion(camera.quaternion, "YXZ");
    rig.position.copy(camera.position); rig.rotation.set(0, e.y, 0);
    camera.position.set(0, 0, 0); camera.quaternion.identity();
    await renderer.xr.setSession(session);
    setMode(xr.mode);
  }
  xr.startSession = startSession;

  if (navigator.xr) {
    for (const [id, mode] of [["enter-vr", "immersive-vr"], ["enter-ar", "immersive-ar"]]) {
      navigator.xr.isSessionSupported(mode).then((ok) => {
        const b = $(id); b.hidden = !ok;
        b.onclick = () => (xr.session ? xr.session.end() : startSession(mode).catch((err) => banner(`${mode}: ${err.message}`)));
      }).catch(() => {});
    }
  } else $("no-xr").hidden = false;

  // The flat view starts behind the robot's start, looking over it.
  placeFlatCamera(camera, orbit, null);
  addEventListener("resize", () => { camera.aspect = innerWidth / innerHeight; camera.updateProjectionMatrix(); renderer.setSize(innerWidth, innerHeight); });
  setInterval(() => getJson("/api/v1/goals").then((g) => { xr.goals = g; showGoals(goals, g); }).catch(() => {}), 2000);

  const clock = new THREE.Clock();
  let hudDue = 0, placed = false;
  renderer.setAnimationLoop(() => {
    const dt = Math.min(clock.getDelta(), 0.1);
    const pose = xr.state && xr.state.pose_world;
    twin.update(pose, dt);
    if (pose && !placed && !xr.session) { placeFlatCamera(camera, orbit, pose); placed = true; }
    if (pose) trail.add(pose);
    if (xr.state) live.material.size = xr.state.point_size_m;
    if (xr.session) {
      const head = renderer.xr.getCamera().getWorldPosition(new THREE.Vector3());
      const visible = xr.session.visibilityState === "visible" && !document.hidden;
      const r = controls.update(xr.session, visible, dt, rig, head);
      if (r.toggled) setMode(controls.mode);
      if (r.estop) { banner("E-STOP (both grips)"); teleop.estop("XR e-stop: both grips"); }
      teleop.tick(r.drive);
      if (xr.mode === "ego" && twin.pose) controls.placeEgo(rig, twin.pose);
      xr.xrFrames += 1;
    } else {
      teleop.tick(null); // the flat page watches; driving is the console's or the headset's
      if (xr.mode === "ego" && twin.pose) {
        controls.placeEgo(camera, twin.pose);
      } else orbit.update();
    }
    renderer.render(scene, camera);
    xr.frames += 1;
    if (performance.now() > hudDue) { hud.draw(hudLines(xr, teleop, controls)); hudDue = performance.now() + 250; }
  });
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

function hudLines(xr, teleop, controls) {
  const s = xr.state;
  const f = (x, d) => (x === null || x === undefined ? "—" : x.toFixed(d));
  if (!s) return [["link: offline (reconnecting)", "#ff6a5a"]];
  const g = xr.goals;
  let goal = "—", task = "—";
  if (g && g.active_route) {
    goal = g.next_index === null ? `${g.active_route}: done` : `${g.active_route}: T${g.next_index + 1} next`;
    if (g.started_s) task = ((g.finished_s || Date.now() / 1000) - g.started_s).toFixed(1) + " s";
  }
  const deadman = controls.last.trigger > 0.5 ? (teleop.driving ? "DRIVING" : "held") : "released";
  return [
    [`link ${s.link_state}  ·  ${xr.mode === "ego" ? "egocentric" : "exocentric"}`, s.link_state === "connected" ? "#7ee08a" : "#ff6a5a"],
    [s.estop ? `E-STOP: ${s.estop_reason}` : "e-stop clear (both grips to latch)", s.estop ? "#ff4a3a" : "#e8ecf2"],
    [`lease ${teleop.leaseMine ? "you" : s.lease_holder || "free"}  ·  trigger ${deadman}`],
    [`cmd ${s.commanded_linear_mps.toFixed(3)} m/s ${s.commanded_angular_rps.toFixed(2)} rad/s`],
    [`meas ${f(s.linear_mps, 3)} m/s ${f(s.angular_rps, 2)} rad/s`],
    [`frames ${s.frames.age_s === null ? "—" : (s.frames.age_s * 1000).toFixed(0)} ms old · ${f(s.frames.rate_hz, 1)} Hz`],
    [`battery ${s.battery_v === null ? "—" : s.battery_v.toFixed(2) + " V"}  ·  goal ${goal}`],
    [`task time ${task}`],
  ];
}

main().catch((e) => { status("XR page failed: " + e.message, true); xr.errors.push(e.message); });
