"""Live-cloud latency: camera frame out of the link → point-cloud message handed to viser.

The default config (configs/sim_maze.yaml: the simulator's HD720 RGB-D camera at 30 Hz, fusion,
the viser view with the maze splats) running in-process, the robot turning slowly so every frame
differs. Stamps (perf_counter): a listener subscribed to `link.rgbd` before the runtime's own
(so it runs first) marks each frame out of the link; the viewer's `cloud_sent` marks the cloud
handed to viser (`add_point_cloud` returned) for one connected view (tests/peers/viser_viewer.py,
straight to viser on loopback; with no ceiling, as the relay gives a browser on loopback: every
point of every frame). Also: the share of that spent in fusion
(`processing_s`), the frames that never reached viser (latest wins: superseded or throttled), and
the point/colour payload bytes per frame sent to each client. Median of 3 repetitions.
Writes bench/results/live_latency.json.
"""

from __future__ import annotations

import asyncio
import json
import os
import pathlib
import sys
import threading
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

from rf.config import load_config  # noqa: E402
from server.runtime import Runtime  # noqa: E402
from server.threaded import free_port  # noqa: E402
from peers.viser_viewer import watch  # noqa: E402

SECONDS = 8.0
WARMUP_S = 2.0
REPS = 3


def describe_config() -> str:
    config = load_config(REPO / "configs" / "sim_maze.yaml")
    camera = config.link.camera
    return (
        f"configs/sim_maze.yaml (sim camera {camera.width}x{camera.height} @ {camera.rate_hz:g} Hz, "
        f"{config.scene.maze.n_gaussians}-Gaussian maze, fusion max_points {config.fusion.max_points})"
    )


def one_run() -> dict:
    config = load_config(REPO / "configs" / "sim_maze.yaml", {"server": {"viser_port": free_port()}})
    runtime = Runtime(config)
    out_s: dict[float, float] = {}
    lock = threading.Lock()
    sent = []
    recording = threading.Event()

    def on_frame(frame) -> None:
        if recording.is_set():
            with lock:
                out_s[frame.stamp_s] = time.perf_counter()

    runtime.link.rgbd.subscribe(on_frame)  # before runtime.start: called before fusion.submit
    runtime.start()
    view = threading.Thread(target=lambda: asyncio.run(watch(f"ws://127.0.0.1:{runtime.viewer.port}", WARMUP_S + SECONDS + 2)),
                            daemon=True)
    view.start()
    while not runtime.viewer.clients():
        time.sleep(0.05)
    for client in runtime.viewer.clients().values():
        client.budget.lift_ceiling()
    runtime.viewer.cloud_sent.subscribe(lambda c: sent.append(c) if recording.is_set() else None)
    lease = runtime.arbiter.acquire_lease("bench")
    try:
        end_s = time.monotonic() + WARMUP_S + SECONDS
        while time.monotonic() < end_s:
            if time.monotonic() > end_s - SECONDS:
                recording.set()
            runtime.arbiter.set_joystick(lease.lease_id, 0.0, 0.6, deadman=True)  # turn in place
            time.sleep(0.05)
        recording.clear()
    finally:
        runtime.close()
    with lock:
        frames_out = dict(out_s)
    matched = [(c, frames_out[c.stamp_s]) for c in sent if c.stamp_s in frames_out]
    latency_ms = np.array([(c.handed_s - t) * 1e3 for c, t in matched])
    payload = np.array([c.payload_bytes for c, _ in matched])
    points = np.array([c.n_points for c, _ in matched])
    stats = runtime.fusion.stats
    return {
        "frames_out_of_link": len(frames_out),
        "clouds_handed_to_viser": len(matched),
        "camera_fps": len(frames_out) / SECONDS,
        "viser_fps": len(matched) / SECONDS,
        "latency_ms": _pct(latency_ms),
        "fusion_processing_ms_last": stats.last_processing_s * 1e3 if stats.last_processing_s else None,
        "points_per_frame_mean": float(points.mean()) if points.size else None,
        "payload_bytes_per_frame_per_client_mean": float(payload.mean()) if payload.size else None,
        "fusion_superseded": stats.superseded,
    }


def _pct(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"n": 0}
    return {"n": int(values.size), "p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max())}


def main() -> None:
    load_at_start = os.getloadavg()[0]
    runs = [one_run() for _ in range(REPS)]
    summary = {
        "latency_p50_ms": float(np.median([r["latency_ms"]["p50"] for r in runs])),
        "latency_p99_ms": float(np.median([r["latency_ms"]["p99"] for r in runs])),
        "camera_fps": float(np.median([r["camera_fps"] for r in runs])),
        "viser_fps": float(np.median([r["viser_fps"] for r in runs])),
        "points_per_frame": float(np.median([r["points_per_frame_mean"] for r in runs])),
        "payload_bytes_per_frame_per_client": float(np.median([r["payload_bytes_per_frame_per_client_mean"] for r in runs])),
    }
    summary["target_p50_lt_30ms_met"] = summary["latency_p50_ms"] < 30.0
    summary["share_of_camera_frames_shown"] = summary["viser_fps"] / summary["camera_fps"]
    results = {
        "config": describe_config(),
        "seconds_per_rep": SECONDS, "reps": REPS,
        "machine": f"{os.cpu_count()} cores (shared, noisy); the simulator's own rendering competes for them",
        "load_average_1min_at_start": load_at_start, "load_average_1min_at_end": os.getloadavg()[0],
        "median_of_reps": summary, "runs": runs,
    }
    for k, v in summary.items():
        print(f"  {k:36s} {v}")
    out = REPO / "bench" / "results" / "live_latency.json"
    out.write_text(json.dumps(results, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
