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
  const rec = recording && recording.recording;
  $("rec-btn").textContent = rec ? "Stop recording" : "Record";
  $("rec-btn").classList.toggle("recording", !!rec);
  $("rec-state").textContent = rec
    ? `${recording.path.split("/").pop()} · ${secs(recording.duration_s)}` +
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
    $("st-phase").textContent = study.phase + (t ? ` · P${String(t.participant).padStart(2, "0")} trial ${t.position}: ${t.condition} on route ${t.route}` : "");
    $("st-time").textContent = study.phase === "running" ? secs(study.elapsed_s) : (study.last_result ? `last ${study.last_result.trial_id}: ${study.last_result.status} ${secs(study.last_result.task_time_s)}` : "");
    $("st-start").disabled = study.phase !== "ready";
    $("st-abort").disabled = study.phase !== "running";
    // A condition locks the camera: the mode buttons show it and cannot change it.
    const locked = study.condition && (study.phase === "ready" || study.phase === "running") ? study.condition.camera : null;
    for (const b of document.querySelectorAll(".seg button")) {
      b.disabled = !!locked;
      if (locked) b.classList.toggle("on", b.dataset.mode === locked);
    }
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
$("st-go").addEventListener("click", () => {
  const n = parseInt($("st-participant").value, 10);
  api("POST", "study/participant", { participant: n }).then(refreshSession).catch((e) => banner("study: " + e.message));
});
$("st-start").addEventListener("click", () => api("POST", "study/start", {}).then(refreshSession).catch((e) => banner("study: " + e.message)));
$("st-abort").addEventListener("click", () => {
  const reason = prompt("Why is this trial aborted? (logged in the results)");
  if (reason) api("POST", "study/abort", { reason }).then(refreshSession).catch((e) => banner("study: " + e.message));
});

refreshSession();
setInterval(refreshSession, 1000);
