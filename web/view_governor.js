// Loaded first in the 3D view's page (/viewer/, before viser's own scripts): the view's side of the
// console that holds it. The console opens the view from its other loopback name where it can
// (127.0.0.1 ↔ localhost: another site, so the browser renders it in another process and a slow
// view cannot block the console's inputs), so the two talk by postMessage, to the console's origin
// only:
//  - keys pressed while the view has focus go to the console (drive keys and Space stop here, so
//    viser's own fly keys do not move the camera), and so does the view losing focus;
//  - the console can cap the view's frame rate ({type: "rf-view-governor", minIntervalMs}): every
//    requestAnimationFrame callback goes through here, the callbacks of one frame run together, and
//    a new frame starts no sooner than minIntervalMs after the last one;
// (The console's tag rides in the view's websocket URL, ?rfTag=, to the relay: storage in a
// cross-site frame may be blocked.)
"use strict";
(() => {
  const params = new URLSearchParams(location.search);
  const consoleOrigin = params.get("rfConsole");  // checked below: this server, either loopback name
  const sameServer = (origin) => {
    try {
      const u = new URL(origin);
      const loopback = (h) => h === "localhost" || h === "127.0.0.1" || h === "[::1]";
      return u.protocol === location.protocol && u.port === location.port &&
        (u.hostname === location.hostname || (loopback(u.hostname) && loopback(location.hostname)));
    } catch (e) { return false; }
  };
  const parentOrigin = consoleOrigin && sameServer(consoleOrigin) ? consoleOrigin : location.origin;

  const governor = { minIntervalMs: 0, frameNow: -1e9, frames: 0 };
  window.rfViewGovernor = governor;  // for tests and the curious
  window.addEventListener("message", (ev) => {
    if (ev.origin !== parentOrigin || ev.source !== window.parent) return;
    if (ev.data && ev.data.type === "rf-view-governor") governor.minIntervalMs = Math.max(0, +ev.data.minIntervalMs || 0);
  });

  const toConsole = (msg) => { if (window.parent !== window) window.parent.postMessage(msg, parentOrigin); };
  const HELD_HERE = new Set(["KeyW", "KeyA", "KeyS", "KeyD", "ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight", "Space"]);
  for (const kind of ["keydown", "keyup"]) {
    window.addEventListener(kind, (e) => {
      if (e.target && e.target.tagName === "INPUT" && e.target.type !== "range") return;  // typing in viser's panel
      if (HELD_HERE.has(e.code)) { e.preventDefault(); e.stopImmediatePropagation(); }
      toConsole({ type: "rf-view-key", kind, code: e.code, repeat: e.repeat });
    }, true);
  }
  window.addEventListener("blur", () => toConsole({ type: "rf-view-blur" }));

  const raf = window.requestAnimationFrame.bind(window);
  const cancel = window.cancelAnimationFrame.bind(window);
  const pending = new Map();  // our id → () => cancels what is waiting (a browser frame or a timer)
  let nextId = 1;
  window.requestAnimationFrame = (callback) => {
    const id = nextId++;
    const run = (now) => {
      const waitMs = governor.minIntervalMs - (now - governor.frameNow);
      if (now !== governor.frameNow && waitMs > 0) {  // not yet: sleep, then take the next frame
        const timer = setTimeout(() => { const frame = raf(run); pending.set(id, () => cancel(frame)); }, waitMs);
        pending.set(id, () => clearTimeout(timer));
        return;
      }
      pending.delete(id);
      if (now !== governor.frameNow) { governor.frameNow = now; governor.frames++; }
      callback(now);
    };
    const frame = raf(run);
    pending.set(id, () => cancel(frame));
    return id;
  };
  window.cancelAnimationFrame = (id) => {
    const stop = pending.get(id);
    if (stop !== undefined) { stop(); pending.delete(id); }
  };
})();
