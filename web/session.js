// Session panel of the operator console: recording toggle, replay controls (when the server
// replays a recording) and the study runner (when it serves a study). Uses console.js's api(),
// banner() and $(); polls GET /api/v1/session once a second.
"use strict";

const session = { recording: null, replay: null, study: null };
window.rfSession = session; // for tests and the curious

function show(id, visible) { $(id).hidden = !visible; }
const secs = (x) => (x === null || x === undefined ? "—" : x.toFixed(1) + " s");

async function refreshSession() {
  let state;
  try { state = await api("GET", "session"); } catch (e) { return; }
  const { recording, replay, study } = state;
  Object.assign(session, state);
  show("session", true);
  // Recording
  const rec = recording && (recording.recording || recording.error);  // a failed one is stopped with the button
  $("rec-btn").textContent = rec ? "Stop recording" : "Record";
  $("rec-btn").classList.toggle("recording", !!rec);
  $("rec-state").textContent = recording && recording.error ? "FAILED: " + recording.error
    : rec ? `${recording.path.split("/").pop()} · ${secs(recording.duration_s)}` +
      (Object.keys(recording.dropped).length ? ` · dropped ${Object.values(recording.dropped).reduce((a, b) => a + b, 0)}` : "")
    : "not recording";
  // Replay
  show("replay", !!replay);
  if (replay) {
    $("rp-pause").textContent = replay.paused ? "Play" : "Pause";
    const seek = $("rp-seek");
    seek.max = replay.duration_s;
    if (document.activeElement !== seek) seek.value = replay.position_s;
    $("rp-pos").textContent = `${secs(replay.position_s)} / ${secs(replay.duration_s)}` + (replay.finished ? " · end" : "");
    if (document.activeElement !== $("rp-rate")) $("rp-rate").value = String(replay.rate);
  }
  // Study
  show("study", !!study);
  if (study) {
    const t = study.trial;
    $("st-name").textContent = study.study;
    $("st-phase").textContent = study.phase + (study.practice ? " (practice)" : "") + (study.redo ? " (redo)" : "") + (t ? ` · P${String(t.participant).padStart(2, "0")} trial ${t.position}: ${t.condition} on route ${t.route}` : "");
    $("st-time").textContent = study.phase === "running" ? secs(study.elapsed_s) : (study.last_result ? `last ${study.last_result.trial_id}: ${study.last_result.status} ${secs(study.last_result.task_time_s)}` : "");
    $("st-start").disabled = study.phase !== "ready";
    $("st-practice").disabled = study.phase !== "ready";
    $("st-abort").disabled = study.phase !== "running";
    // (The condition's locks on layers, caps, route and camera: console.js, from the telemetry.)
  }
}

$("rec-btn").addEventListener("click", () => {
  const rec = session.recording && session.recording.recording;
  api("POST", rec ? "recording/stop" : "recording/start", {}).then(refreshSession).catch((e) => banner("recording: " + e.message));
});
$("rp-pause").addEventListener("click", () => {
  api("POST", "replay/pause", { paused: !(session.replay && session.replay.paused) }).then(refreshSession).catch((e) => banner(e.message));
});
$("rp-seek").addEventListener("change", (e) => api("POST", "replay/seek", { position_s: +e.target.value }).then(refreshSession).catch((err) => banner(err.message)));
$("rp-rate").addEventListener("change", (e) => api("POST", "replay/rate", { rate: +e.target.value }).then(refreshSession).catch((err) => banner(err.message)));
// While a lease is held, study actions are the driver's: this console's lease id, when it drives.
const driver = () => (rf.leaseId ? { lease_id: rf.leaseId } : {});
function studyAction(path, body) {
  api("POST", "study/" + path, { ...body, ...driver() }).then(refreshSession).catch((e) => banner("study: " + e.message));
}
$("st-go").addEventListener("click", () => studyAction("participant", { participant: parseInt($("st-participant").value, 10) }));
$("st-start").addEventListener("click", () => studyAction("start", {}));
$("st-practice").addEventListener("click", () => studyAction("start", { practice: true }));
$("st-redo").addEventListener("click", () => {
  const position = parseInt(prompt("Redo which trial of this participant (1, 2, 3…)?") || "", 10);
  if (position) studyAction("redo", { participant: parseInt($("st-participant").value, 10), position });
});
$("st-abort").addEventListener("click", () => {
  const reason = prompt("Why is this trial aborted? (logged in the results)");
  if (reason) studyAction("abort", { reason });
});

refreshSession();
setInterval(refreshSession, 1000);
