// Loaded first in the 3D view's page (/viewer/, before viser's own scripts): lets the console that
// holds the view cap the view's frame rate. The view shares the console's main thread; in a browser
// that renders slowly (software WebGL) an uncapped view leaves the console no time for its inputs.
// Every requestAnimationFrame callback of the page goes through here; callbacks of one frame run
// together, and a new frame starts no sooner than `minIntervalMs` after the last one.
"use strict";
(() => {
  const raf = window.requestAnimationFrame.bind(window);
  const cancel = window.cancelAnimationFrame.bind(window);
  const governor = { minIntervalMs: 0, frameNow: -1e9, frames: 0 };
  const pending = new Map();  // our id → () => cancels what is waiting (a browser frame or a timer)
  let nextId = 1;
  window.rfViewGovernor = governor;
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
