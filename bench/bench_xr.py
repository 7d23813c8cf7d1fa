"""Benchmark: what the WebXR page downloads and receives.

1. The scene: bytes per Gaussian and download size of `GET /api/v1/scene.spz` (our SPZ v3 writer)
   against the same scene as INRIA PLY and as `.splat`, for the sim's 200k-Gaussian maze (SH 0, the
   default served scene), the guitar fixture (a real 90,854-Gaussian capture, SH 0) and a
   727,019-Gaussian SH-3 scene (the paper's room size; random attributes, so gzip finds less to
   squeeze than in a trained scene: an upper bound for SPZ). Also the SPZ encode time (once per
   server start; cached).
2. The live cloud to one XR client: bytes per message and server encode time per frame for an
   HD720 RGB-D frame fused with the served config (1 cm voxels, 0.1–2.5 m, 60k points cap), against
   what viser sends for the same cloud (float16 positions + u8 colours through
   `scene.add_point_cloud`), and what that is at 30 Hz.
3. On the wire, bytes per point, for that frame and a real Redwood RGB-D frame (../shared/fixtures):
   our message now (version 2: delta-coded int16 planes + RGB565; plain to a page on loopback,
   deflated at level 1 in the route's worker thread beyond it) against before, the named baseline:
   the version-1 layout (int16 + u8 RGB) through the websocket's permessage-deflate, which the
   server accepted then (12-bit window, memLevel 5, on the event loop), and viser's payload
   (float16 + u8) the same way.
4. In Debian's Chromium (software WebGL is no GPU: CPU-side figures only): JavaScript time to
   ingest one such message into the page's THREE.Points (decode + buffer update, measured in the
   page with performance.now()).

    .venv/bin/python bench/bench_xr.py [--reps 15]
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import pathlib
import platform
import statistics
import sys
import tempfile
import time
import zlib

import cv2
import numpy as np
import viser
import viser.transforms as vtf

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "tests"))
from bench_fusion import synth_room_frame  # noqa: E402  (the same realistic HD720 frame)

from rf.camera import PinholeCamera  # noqa: E402
from rf.config import load_config, parse_config  # noqa: E402
from rf.fusion import FusionPipeline, PoseBuffer  # noqa: E402
from rf.links.base import RgbdFrame  # noqa: E402
from rf.scene.io import load_scene, save_scene  # noqa: E402
from rf.scene.spz_writer import encode_spz  # noqa: E402
from rf.scene.synthetic import random_scene  # noqa: E402
from server.routes.live_points import DEFAULT_POINT_BUDGET, cloud_message  # noqa: E402

REPO = pathlib.Path(__file__).resolve().parent.parent
RESULTS = REPO / "bench" / "results" / "xr.json"
FIXTURES = pathlib.Path(os.environ.get("RF_FIXTURES", REPO.parent / "shared" / "fixtures"))
CHROMIUM = "/usr/bin/chromium"


def scene_sizes(name: str, scene, tmp: pathlib.Path) -> dict:
    started = time.perf_counter()
    spz = encode_spz(scene, compresslevel=1)  # as served (server.scene_spz)
    encode_s = time.perf_counter() - started
    sizes = {"spz": len(spz)}
    for ext in ("ply", "splat"):
        path = tmp / f"{name}.{ext}"
        save_scene(scene, path)
        sizes[ext] = path.stat().st_size
        path.unlink()
    n = scene.count
    row = {"gaussians": n, "sh_degree": scene.sh_degree, "spz_encode_s": round(encode_s, 2)}
    for ext, size in sizes.items():
        row[ext] = {"MB": round(size / 1e6, 2), "bytes_per_gaussian": round(size / n, 1)}
    row["ply_over_spz"] = round(sizes["ply"] / sizes["spz"], 1)
    row["splat_over_spz"] = round(sizes["splat"] / sizes["spz"], 2)
    print(f"{name:28s} {n:8d} G, SH {scene.sh_degree}:  SPZ {sizes['spz'] / n:6.1f} B/G ({sizes['spz'] / 1e6:6.1f} MB, "
          f"{encode_s:5.1f} s)  PLY {sizes['ply'] / n:6.1f} B/G ({sizes['ply'] / 1e6:6.1f} MB)  "
          f".splat {sizes['splat'] / n:5.1f} B/G ({sizes['splat'] / 1e6:5.1f} MB)")
    return row


def median_ms(fn, reps: int) -> float:
    fn()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def live_cloud(reps: int) -> tuple[dict, bytes]:
    config = load_config(REPO / "configs" / "sim_maze.yaml")
    frame, _ = synth_room_frame()
    pipeline = FusionPipeline(config.fusion, vtf.SE3.identity(), vtf.SE3.identity(), PoseBuffer())
    pipeline.start()
    cloud = pipeline.fuse(frame)
    pipeline.close()
    n = len(cloud)
    message, _ = cloud_message(cloud, DEFAULT_POINT_BUDGET, 1)
    ours_ms = median_ms(lambda: cloud_message(cloud, DEFAULT_POINT_BUDGET, 1), reps)

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        def viser_send():
            server.scene.add_point_cloud("/live", points=cloud.points_world, colors=cloud.colors, point_size=0.012,
                                         point_shape="rounded", precision="float16")
        viser_ms = median_ms(viser_send, reps)
    finally:
        server.stop()
    viser_bytes = n * (3 * 2 + 3)  # float16 xyz + u8 rgb, the payload viser's message carries
    row = {
        "frame": f"{frame.camera.width}x{frame.camera.height} synthetic room (bench_fusion), fused with configs/sim_maze.yaml",
        "points": n,
        "ours": {"bytes_per_message": len(message), "bytes_per_point": round(len(message) / n, 2),
                 "MB_per_s_at_30Hz": round(30 * len(message) / 1e6, 2), "encode_ms": round(ours_ms, 3)},
        "viser": {"payload_bytes": viser_bytes, "bytes_per_point": 9.0, "MB_per_s_at_30Hz": round(30 * viser_bytes / 1e6, 2),
                  "add_point_cloud_ms": round(viser_ms, 3)},
        "encode_speedup_vs_viser": round(viser_ms / ours_ms, 1),
    }
    row["on_the_wire_bytes_per_point"] = {"synthetic_room_720p": wire_sizes(cloud, reps)}
    redwood = redwood_cloud(config)
    if redwood is not None:
        row["on_the_wire_bytes_per_point"]["redwood_real_frame"] = wire_sizes(redwood, reps)
    for name, w in row["on_the_wire_bytes_per_point"].items():
        print(f"  on the wire, {name} ({w['points']} points), B/pt: now {w['now']['loopback_page']} on loopback, "
              f"{w['now']['remote_page_deflated']} remote (+{w['now']['deflate_ms']} ms); before "
              f"{w['before']['version_1_socket_deflate']} (viser's {w['before']['viser_payload_socket_deflate']})")
    print(f"live cloud {n} points: ours {len(message)} B/message ({30 * len(message) / 1e6:.2f} MB/s at 30 Hz), encode "
          f"{ours_ms:.2f} ms;  viser {viser_bytes} B payload, add_point_cloud {viser_ms:.2f} ms  "
          f"(ours {viser_ms / ours_ms:.1f}x faster)")
    return row, message


def socket_deflated(message: bytes) -> int:
    """Bytes of `message` through the websocket's permessage-deflate as uvicorn offered it before
    `server.app.uvicorn_config` turned it off (websockets' server factory: 12-bit window, memLevel 5,
    zlib's default level; one message, a fresh context)."""
    compressor = zlib.compressobj(zlib.Z_DEFAULT_COMPRESSION, zlib.DEFLATED, -12, 5)
    return len(compressor.compress(message) + compressor.flush(zlib.Z_SYNC_FLUSH)) - 4  # the 00 00 ff ff tail is not sent


def wire_sizes(cloud, reps: int) -> dict:
    """Bytes a point on the wire: ours now (plain to a page on loopback, deflated in the worker
    thread beyond it) against before (the version-1 layout, and viser's payload, through the
    socket's deflate on the event loop)."""
    n = len(cloud)
    plain, _ = cloud_message(cloud, n, 1)
    deflated, _ = cloud_message(cloud, n, 1, deflate=True)
    points = cloud.points_world.astype(np.float64)
    origin = 0.5 * (points.min(0) + points.max(0))
    step = max(np.ptp(points, axis=0).max() / 65534, 1e-5)
    version_1 = (bytes(40) + np.round((points - origin) / step).astype("<i2").tobytes()
                 + np.ascontiguousarray(cloud.colors, np.uint8).tobytes())
    viser_payload = cloud.points_world.astype("<f2").tobytes() + np.ascontiguousarray(cloud.colors, np.uint8).tobytes()
    return {
        "points": n,
        "now": {"loopback_page": round(len(plain) / n, 2), "remote_page_deflated": round(len(deflated) / n, 2),
                "deflate_ms": round(median_ms(lambda: cloud_message(cloud, n, 1, deflate=True), reps)
                                    - median_ms(lambda: cloud_message(cloud, n, 1), reps), 2)},
        "before": {"version_1_socket_deflate": round(socket_deflated(version_1) / n, 2),
                   "viser_payload_socket_deflate": round(socket_deflated(viser_payload) / n, 2)},
    }


def redwood_cloud(config):
    """Frame 0 of the Redwood fixture (PrimeSense, 640×480, mm depth) fused with the served config."""
    root = FIXTURES / "rgbd" / "redwood"
    if not root.is_dir():
        return None
    info = json.loads((root / "camera_primesense.json").read_text())
    K = np.asarray(info["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T  # stored column-major
    camera = PinholeCamera.from_K(K, info["width"], info["height"])
    depth = cv2.imread(str(root / "depth" / "00000.png"), cv2.IMREAD_UNCHANGED)
    rgb = np.ascontiguousarray(cv2.imread(str(root / "color" / "00000.jpg"), cv2.IMREAD_COLOR)[:, :, ::-1])
    pipeline = FusionPipeline(config.fusion, vtf.SE3.identity(), vtf.SE3.identity(), PoseBuffer())
    return pipeline.fuse(RgbdFrame(0.0, depth, 0.001, camera, rgb, "rgb", vtf.SE3.identity()))


def browser_ingest(message: bytes, reps: int) -> dict:
    from playwright.sync_api import sync_playwright

    from server.auth import AuthPolicy
    from server.runtime import Runtime
    from server.threaded import ThreadedServer, free_port
    from test_console_browser import CHROMIUM_ARGS

    config = parse_config({"link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
                           "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
                           "scene": {"maze": {"n_gaussians": 2000, "seed": 0}},
                           "server": {"viser_port": free_port()}}, REPO / "configs")
    served = ThreadedServer(Runtime(config, with_viewer=False), AuthPolicy(None, loopback=True))
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 640, "height": 400})
            page.goto(served.url + "/xr/")
            page.wait_for_function("() => window.rfxr && window.rfxr.livePoints && window.rfxr.scene.status === 'loaded'",
                                   timeout=60_000)
            times = page.evaluate(
                """([b64, reps]) => {
                    const bytes = Uint8Array.from(atob(b64), (c) => c.charCodeAt(0));
                    const live = window.rfxr.livePoints, out = [];
                    live.ingest(bytes.slice().buffer);  // warm-up (JIT)
                    for (let i = 0; i < reps; i++) {
                        const buffer = bytes.slice().buffer;  // a fresh message, as from the socket
                        const t0 = performance.now();
                        live.ingest(buffer);
                        out.push(performance.now() - t0);
                    }
                    return out;
                }""",
                [base64.b64encode(message).decode(), reps],
            )
            version = browser.version
            browser.close()
    finally:
        served.close()
    ms = statistics.median(times)
    print(f"Chromium {version}: ingest one {len(message)}-byte message in {ms:.2f} ms (median of {reps})")
    return {"chromium": version, "ingest_ms_median": round(ms, 3), "ingest_ms_max": round(max(times), 3), "reps": reps,
            "note": "undo the int16 deltas → float32 positions, RGB565 → u8 colours, mark the buffer ranges; the GPU upload "
                    "happens at the next render and is not included (software WebGL)"}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=15)
    args = parser.parse_args()
    results: dict = {
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared, noisy)",
        "load_average_1min_at_start": os.getloadavg()[0],
        "scenes": {},
    }
    from rf.sim.maze import load_maze
    from rf.sim.maze_scene import build_maze_scene

    with tempfile.TemporaryDirectory() as tmp:
        tmp = pathlib.Path(tmp)
        maze = build_maze_scene(load_maze(REPO / "configs" / "maze.yaml"), 200_000, 0)
        results["scenes"]["maze_200k"] = scene_sizes("maze_200k", maze, tmp)
        guitar = FIXTURES / "splats" / "guitar.compressed.ply"
        if guitar.is_file():
            results["scenes"]["guitar_real_capture"] = scene_sizes("guitar (real capture)", load_scene(guitar), tmp)
        results["scenes"]["synthetic_727k_sh3"] = scene_sizes("synthetic 727k SH-3", random_scene(727_019, 3, seed=0), tmp)
    results["live_cloud"], message = live_cloud(args.reps)
    if os.path.exists(CHROMIUM):
        results["browser_ingest"] = browser_ingest(message, max(args.reps, 30))
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
