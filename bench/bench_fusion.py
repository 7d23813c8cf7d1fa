"""Benchmark: one HD720 RGB-D frame → world points (1 cm voxels, 0.1–2.5 m), ours vs Open3D.

The frame is a ray-cast room (ZED Mini–like camera: 1280×720, ~85°×54°): floor, walls 0.3–4 m away,
boxes, a near obstacle, quadratic depth noise, mm quantisation, a stereo-occlusion band and random
holes. The same frame goes through
  ours:   rf.fusion.FusionPipeline.fuse (default config: voxel_mode "first"), and
  Open3D: RGBDImage.create_from_color_and_depth → PointCloud.create_from_rgbd_image → transform →
          voxel_down_sample,
and the outputs are compared by count and symmetric Chamfer distance. Also times the depth-image
kernel alone (rf.fusion.image_voxels, numba), the voxel step of (N, 3) clouds with alternatives
(np.unique, torch.unique, ours) on the same keys, and the kernel's JIT cost at start-up: a fresh
process with an empty numba cache (cold) and one with the cache on disk (warm).

    .venv/bin/python bench/bench_fusion.py [--reps 25]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import viser.transforms as vtf

from rf import voxel
from rf.camera import PinholeCamera
from rf.frames import camera_mount, se2_to_se3
from rf.fusion import FusionConfig, FusionPipeline, PoseBuffer
from rf.fusion import image_voxels
from rf.links.base import RgbdFrame

RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "fusion.json"


def _boxes_hit(origin: np.ndarray, dirs: np.ndarray, lo: np.ndarray, hi: np.ndarray, inside: bool) -> np.ndarray:
    """Ray parameter of the first hit with an axis-aligned box (slab method); (M,) float64, inf = miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - origin) / dirs  # (M, 3)
        t2 = (hi - origin) / dirs
    t_near = np.nanmax(np.minimum(t1, t2), axis=1)
    t_far = np.nanmin(np.maximum(t1, t2), axis=1)
    if inside:  # leaving the room
        return t_far
    hit = (t_near <= t_far) & (t_near > 0)
    return np.where(hit, t_near, np.inf)


def synth_room_frame(seed: int = 0) -> tuple[RgbdFrame, "np.ndarray"]:
    """A realistic HD720 frame and its T_world_camera (as (4, 4))."""
    rng = np.random.default_rng(seed)
    cam = PinholeCamera.from_fov(np.deg2rad(54.0), 1280, 720)
    T_world_base = se2_to_se3(0.4, 0.2, 0.35)
    T_world_camera = T_world_base @ camera_mount(0.08, 0.0, 0.16, pitch_down_rad=0.12)
    M = T_world_camera.as_matrix()
    v, u = np.mgrid[0 : cam.height, 0 : cam.width]
    rays_cam = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u, dtype=np.float64)], -1)
    dirs = rays_cam.reshape(-1, 3) @ M[:3, :3].T  # (HW, 3) world, with z_cam = 1 per unit t
    origin = M[:3, 3]
    room_lo, room_hi = np.array([-0.9, -1.5, 0.0]), np.array([3.8, 2.0, 2.5])
    t = _boxes_hit(origin, dirs, room_lo, room_hi, inside=True)
    boxes = [
        ([0.88, 0.05, 0.0], [1.0, 0.25, 0.12]),  # a low obstacle ~0.4–0.5 m ahead, to the right
        ([1.4, -0.6, 0.0], [1.9, -0.1, 0.5]),
        ([2.2, 0.5, 0.0], [2.8, 1.2, 0.9]),
        ([1.0, 1.1, 0.0], [1.6, 1.3, 0.75]),  # a maze-like wall piece
        ([3.0, -1.0, 0.0], [3.3, 0.2, 1.2]),
    ]
    for lo, hi in boxes:
        t = np.minimum(t, _boxes_hit(origin, dirs, np.array(lo), np.array(hi), inside=False))
    z = t.reshape(cam.height, cam.width)  # t is z because rays have unit z in the camera frame
    z = z + rng.normal(0.0, 1.0, z.shape) * 0.0015 * z * z  # stereo noise grows with z²
    depth_mm = np.clip(np.round(z * 1000.0), 0, 65535).astype(np.uint16)
    depth_mm[:, :40] = 0  # left band the second stereo view does not see
    depth_mm[rng.random(depth_mm.shape) < 0.03] = 0  # dropouts
    depth_mm[z > 4.5] = 0
    # Colour: a world-space checker on every surface, shaded by height.
    p = origin + dirs * t[:, None]
    checker = (np.floor(p[:, 0] * 5) + np.floor(p[:, 1] * 5) + np.floor(p[:, 2] * 5)) % 2
    rgb = np.stack([80 + 120 * checker, 60 + 60 * (p[:, 2] / 2.5), 200 - 100 * checker], -1)
    rgb = np.clip(rgb + rng.normal(0, 6, rgb.shape), 0, 255).astype(np.uint8).reshape(cam.height, cam.width, 3)
    # Shift the world off the 1 cm grid: the room's planes at round coordinates (floor at z = 0)
    # would otherwise straddle voxel faces in our world-aligned grid and double their voxels.
    T_world_camera = vtf.SE3.from_translation(np.array([0.0043, 0.0061, 0.0052])) @ T_world_camera
    return RgbdFrame(0.0, depth_mm, 0.001, cam, rgb, "rgb", T_world_camera), T_world_camera.as_matrix()


def _median_ms(fn, reps: int) -> tuple[float, object]:
    out = fn()  # warm-up (caches, allocator)
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), out


def chamfer_m(a: np.ndarray, b: np.ndarray) -> dict[str, float]:
    from scipy.spatial import cKDTree

    d_ab = cKDTree(b).query(a)[0]
    d_ba = cKDTree(a).query(b)[0]
    return {
        "chamfer_mean_m": float(0.5 * (d_ab.mean() + d_ba.mean())),
        "ours_to_o3d_p95_m": float(np.percentile(d_ab, 95)),
        "o3d_to_ours_p95_m": float(np.percentile(d_ba, 95)),
    }


_JIT_PROBE = """
import time
t0 = time.perf_counter()
from rf.fusion import image_voxels
t1 = time.perf_counter()
image_voxels.warm_up()
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def jit_compile_s() -> dict[str, float]:
    """Seconds to import the kernel module (numba included) and to `warm_up()`, cold then warm cache."""
    out: dict[str, float] = {}
    root = pathlib.Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as cache:
        for label in ("cold", "warm"):  # the first run fills the empty cache, the second loads it
            env = {**os.environ, "NUMBA_CACHE_DIR": cache}
            res = subprocess.run([sys.executable, "-c", _JIT_PROBE], cwd=root, env=env, capture_output=True, text=True, check=True)
            imp, warm = (float(x) for x in res.stdout.split())
            out[f"import_{label}"], out[f"warm_up_{label}"] = imp, warm
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=25)
    args = parser.parse_args()
    import open3d as o3d
    import torch

    torch.set_num_threads(1)  # the voxel alternative below; the pipeline itself does not use torch
    frame, M = synth_room_frame()
    cam = frame.camera
    base = dict(min_range_m=0.1, max_range_m=2.5, voxel_size_m=0.01, max_points=5_000_000)
    results: dict[str, object] = {
        "frame": f"{cam.width}x{cam.height} synthetic room, u16 mm, "
        f"{int(np.count_nonzero(frame.depth))} readings",
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared, noisy)",
        "reps": args.reps,
        "load_average_1min_at_start": os.getloadavg()[0],
    }

    def o3d_run():
        color = o3d.geometry.Image(np.ascontiguousarray(frame.color))
        depth = o3d.geometry.Image(frame.depth)
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            color, depth, depth_scale=1000.0, depth_trunc=2.5, convert_rgb_to_intensity=False
        )
        intr = o3d.camera.PinholeCameraIntrinsic(cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy)
        pcd = o3d.geometry.PointCloud.create_from_rgbd_image(rgbd, intr)
        pcd.transform(M)
        return pcd.voxel_down_sample(0.01)

    # Alternating blocks of a few repetitions: all contenders see the same drift in machine load,
    # and none runs in the wake of another's worker threads.
    variants = {"open3d": o3d_run}
    pipes = {"ours": FusionPipeline(FusionConfig(**base), vtf.SE3.identity(), vtf.SE3.identity(), PoseBuffer())}
    pipes["ours"].start()  # compiles the kernel, as the server does; fuse() below runs on this thread
    variants["ours"] = pipes["ours"].fuse
    outputs = {name: (fn() if name == "open3d" else fn(frame)) for name, fn in variants.items()}  # warm-up
    times: dict[str, list[float]] = {name: [] for name in variants}
    block = 5
    for _ in range(max(1, args.reps // block)):
        for name, fn in variants.items():
            for _ in range(block):
                t0 = time.perf_counter()
                outputs[name] = fn() if name == "open3d" else fn(frame)
                times[name].append(time.perf_counter() - t0)
    pipes["ours"].close()
    o3d_ms = 1e3 * statistics.median(times["open3d"])
    o3d_pts = np.asarray(outputs["open3d"].points)
    results["open3d"] = {"median_ms": o3d_ms, "points": int(o3d_pts.shape[0]), "threads": "Open3D default (OpenMP, all cores)"}
    print(f"Open3D              {o3d_ms:7.2f} ms  {o3d_pts.shape[0]:7d} points")
    for name in pipes:
        cloud = outputs[name]
        ms = 1e3 * statistics.median(times[name])
        per_block = statistics.median(
            statistics.median(times["open3d"][i : i + block]) / statistics.median(times[name][i : i + block])
            for i in range(0, len(times[name]), block)
        )
        entry = {
            "median_ms": ms,
            "points": len(cloud),
            "speedup_vs_open3d": o3d_ms / ms,
            "speedup_median_over_blocks": per_block,
            "dropped": cloud.dropped,
        }
        entry.update(chamfer_m(cloud.points_world.astype(np.float64), o3d_pts))
        results[name] = entry
        print(
            f"{name:19s} {ms:7.2f} ms  {len(cloud):7d} points  ×{o3d_ms / ms:5.1f} (per block ×{per_block:4.1f})  "
            f"Chamfer {1e3 * entry['chamfer_mean_m']:.2f} mm"
        )

    # The voxel step alone, on the keys of this frame's kept points.
    pipe = FusionPipeline(FusionConfig(**{**base, "voxel_size_m": 0.0}), vtf.SE3.identity(), vtf.SE3.identity(), PoseBuffer())
    pts = pipe.fuse(frame).points_world
    keys = voxel.voxel_keys(pts, 0.01)
    tk = torch.from_numpy(keys)
    alts = {
        "np_unique_return_index": lambda: np.unique(keys, return_index=True)[1],
        "torch_unique_1thread": lambda: torch.unique(tk, return_inverse=True)[1],
        "ours_run_heads_packed_sort": lambda: voxel.voxel_first(keys),
    }
    results["voxel_step_ms"] = {"points_in": int(keys.shape[0])}
    for name, fn in alts.items():
        ms, _ = _median_ms(fn, args.reps)
        results["voxel_step_ms"][name] = ms
        print(f"voxel step {name:28s} {ms:7.2f} ms on {keys.shape[0]} points")
    ms, _ = _median_ms(lambda: voxel.voxel_keys(pts, 0.01), args.reps)
    results["voxel_step_ms"]["keys_from_points"] = ms
    ms, _ = _median_ms(lambda: image_voxels.first_pixel_per_voxel(frame.depth, 0.001, cam, M, 0.01, 0.1, 2.5), args.reps)
    results["image_kernel_ms"] = ms
    print(f"image kernel alone (range, placement, first pixel per voxel) {ms:7.2f} ms on {cam.width}x{cam.height}")
    results["jit_compile_s"] = jit_compile_s()
    print("JIT (fresh process each): " + ", ".join(f"{k} {v:.2f} s" for k, v in results["jit_compile_s"].items()))

    results["load_average_1min_at_end"] = os.getloadavg()[0]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
