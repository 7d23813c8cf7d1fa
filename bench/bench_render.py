"""Headless 3DGS render speed: the tiled torch rasteriser vs a straightforward per-tile loop.

Scene: the simulator's maze as 150,000 Gaussians (rf.sim.maze_scene), seen from inside by the
robot's follow camera at the route's goal poses and from a corner overview. Resolutions 640×480
and 1280×720. Each figure is the median over frames after one warm-up render per view; wall
time and process CPU time are both reported (this 2-core machine is shared with other jobs, so
wall time is noisy — the load average is recorded). Memory: peak RSS growth during a frame
(sampled from /proc) and the rasteriser's own working set (pair arrays + one chunk).

The reference is the obvious implementation kept here: for each 16×16 tile, gather the splats
whose footprint overlaps it, sort them by depth, composite all of them with a cumulative product
(same projection, colours and 3DGS blending rules, so the images must agree). It is timed on the
overview, the deepest view, interleaved frame by frame with tiled renders of the same view so
that the ratio compares runs under the same machine load.

Everything is run with 2 and with 1 torch intra-op threads: on this shared, oversubscribed
machine OpenMP's spinning workers inflate both wall and CPU time when a core is taken away, and
the single-thread figures are the steadier ones.

    .venv/bin/python bench/bench_render.py [--frames 5] [--threads 2,1] [--quick]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import statistics
import threading
import time

import numpy as np
import torch

from rf.frames import se2_to_se3
from rf.render.cameras import FollowCameraConfig, RenderCamera
from rf.render.projection import MIN_ALPHA, Projected, project
from rf.render.rasterizer import MAX_ALPHA, MIN_TRANSMITTANCE
from rf.render.renderer import Renderer
from rf.render.sh import sh_to_rgb
from rf.sim.maze import load_maze
from rf.sim.maze_scene import build_maze_scene

RESULTS = pathlib.Path(__file__).parent / "results" / "render.json"
N_GAUSSIANS = 150_000


def reference_rasterize(proj: Projected, colors: torch.Tensor, width: int, height: int, ts: int = 16) -> torch.Tensor:
    """(H, W, 3) over black: per-tile Python loop, every overlapping splat composited at once."""
    image = torch.zeros(height, width, 3)
    u, v, r = proj.mean2d[:, 0], proj.mean2d[:, 1], proj.radius
    for y0 in range(0, height, ts):
        for x0 in range(0, width, ts):
            x1, y1 = min(x0 + ts, width), min(y0 + ts, height)
            hit = (u + r >= x0) & (u - r <= x1 - 1) & (v + r >= y0) & (v - r <= y1 - 1)
            ids = torch.nonzero(hit).squeeze(1)
            if ids.numel() == 0:
                continue
            ids = ids[torch.argsort(proj.depth[ids], stable=True)]
            py, px = torch.meshgrid(torch.arange(y0, y1).float(), torch.arange(x0, x1).float(), indexing="ij")
            dx = px.reshape(1, -1) - u[ids, None]  # (K, P)
            dy = py.reshape(1, -1) - v[ids, None]
            a, b, c = proj.conic[ids].unbind(-1)
            power = -0.5 * (a[:, None] * dx * dx + c[:, None] * dy * dy) - b[:, None] * dx * dy
            alpha = (proj.opacity[ids, None] * torch.exp(power)).clamp_max(MAX_ALPHA)
            alpha = torch.where(alpha >= MIN_ALPHA, alpha, 0.0)
            t_after = torch.cumprod(1 - alpha, dim=0)  # (K, P)
            t_before = torch.cat([torch.ones_like(t_after[:1]), t_after[:-1]])
            weight = torch.where(t_after >= MIN_TRANSMITTANCE, alpha * t_before, 0.0)
            image[y0:y1, x0:x1] = (weight.T @ colors[ids]).reshape(y1 - y0, x1 - x0, 3)
    return image


class RssPeak:
    """Peak resident set size while the block runs, sampled every millisecond from /proc."""

    def __init__(self) -> None:
        self.page = os.sysconf("SC_PAGE_SIZE")
        self.peak = 0
        self._stop = threading.Event()

    def rss(self) -> int:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * self.page

    def __enter__(self) -> "RssPeak":
        self.base = self.rss()
        self.peak = self.base
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self) -> None:
        while not self._stop.is_set():
            self.peak = max(self.peak, self.rss())
            time.sleep(0.001)

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()
        self.peak = max(self.peak, self.rss())

    @property
    def growth_mib(self) -> float:
        return (self.peak - self.base) / 2**20


def cameras(width: int, height: int) -> dict[str, RenderCamera]:
    maze = load_maze()
    follow = FollowCameraConfig()
    intr = RenderCamera.intrinsics_from_fov(width, height, follow.vertical_fov_deg)
    views = {"overview": RenderCamera.look_at([-1.6, -1.6, 1.4], [0.3, 0.3, 0.0], intr)}
    for goal in next(iter(maze.routes.values())).goals:
        views[f"follow_{goal.name}"] = RenderCamera.follow(se2_to_se3(goal.x_m, goal.y_m, goal.yaw_rad), intr, follow)
    return views


def measure(fn) -> tuple[float, float, float]:
    """(wall s, CPU s, RSS growth MiB) of one call."""
    with RssPeak() as peak:
        w, c = time.perf_counter(), time.process_time()
        fn()
        wall, cpu = time.perf_counter() - w, time.process_time() - c
    return wall, cpu, peak.growth_mib


def time_frames(fn, frames: int) -> tuple[float, float, float]:
    """(median wall s, median CPU s, max RSS growth MiB) over `frames` calls after a warm-up."""
    fn()
    runs = [measure(fn) for _ in range(frames)]
    return statistics.median(r[0] for r in runs), statistics.median(r[1] for r in runs), max(r[2] for r in runs)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="one view, 3 frames, no 1280x720 reference")
    parser.add_argument("--threads", default="2,1", help="torch intra-op thread counts to sweep, e.g. 2,1")
    args = parser.parse_args()
    frames = 3 if args.quick else args.frames
    ref_frames = 1 if args.quick else 3

    load_before = os.getloadavg()
    scene = build_maze_scene(load_maze(), N_GAUSSIANS, seed=0)
    renderer = Renderer(scene)
    settings = renderer.settings.raster
    results: dict = {
        "scene": f"rf.sim.maze_scene.build_maze_scene(default maze, {scene.count} Gaussians, seed 0), SH degree {scene.sh_degree}",
        "device": str(renderer.device),
        "cpu_count": os.cpu_count(),
        "frames_per_figure": frames,
        "raster_settings": {
            "tile_size": settings.tile_size,
            "chunk_gaussians": settings.chunk_gaussians,
            "max_chunk_elements": settings.max_chunk_elements,
        },
        "load_average_before": load_before,
        "threads": {},
    }
    for threads in (int(t) for t in args.threads.split(",")):
        torch.set_num_threads(threads)
        print(f"--- {threads} torch thread(s)")
        results["threads"][str(threads)] = sweep(renderer, scene.count, frames, ref_frames, args.quick)
    results["load_average_after"] = os.getloadavg()
    results["peak_rss_mib_process"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {RESULTS}")


def sweep(renderer: Renderer, n_gaussians: int, frames: int, ref_frames: int, quick: bool) -> dict:
    """Both resolutions, every view, and the reference on the overview."""
    by_resolution: dict = {}
    for width, height in ((640, 480), (1280, 720)):
        views = cameras(width, height)
        if quick:
            views = dict(list(views.items())[:1])
        per_view = {}
        for name, cam in views.items():
            wall, cpu, rss = time_frames(lambda: renderer.render(cam), frames)
            out = renderer.render(cam)
            st = out.stats
            # Working set of the tiled pass: per-pair arrays (index, tile, 6 coefficients,
            # 5 rgbz1, keys) and the chunk temporaries (about 4 live (B, K, P) float32 tensors).
            pair_bytes = st.intersections * (8 + 8 + 8 + 6 * 4 + 5 * 4)
            per_view[name] = {
                "wall_s": round(wall, 4),
                "cpu_s": round(cpu, 4),
                "rss_growth_mib": round(rss, 1),
                "working_set_mib": round((pair_bytes + 4 * 4 * st.peak_chunk_elements) / 2**20, 1),
                "pixels_x_gaussians_mib": round(width * height * n_gaussians * 4 / 2**20),
                "visible": st.visible,
                "intersections": st.intersections,
                "rounds": st.rounds,
                "coverage": round(float(np.isfinite(out.depth).mean()), 3),
            }
            print(f"{width}x{height} {name:>10}: {wall * 1000:7.1f} ms wall, {cpu * 1000:7.1f} ms CPU, "
                  f"RSS +{rss:.0f} MiB, {st.visible} visible, {st.intersections} pairs")  # fmt: skip
        entry = {
            "views": per_view,
            "median_wall_s": round(statistics.median(v["wall_s"] for v in per_view.values()), 4),
            "median_cpu_s": round(statistics.median(v["cpu_s"] for v in per_view.values()), 4),
        }
        if not (quick and width > 640):
            # The reference on one view (the overview, the deepest one), same inputs.
            cam = views["overview"]
            k = cam.intrinsics
            T = cam.T_camera_world.as_matrix()
            with torch.inference_mode():
                proj = project(
                    renderer.means, renderer.covars, renderer.opacities,
                    torch.tensor(T[:3, :3], dtype=torch.float32), torch.tensor(T[:3, 3], dtype=torch.float32),
                    k.fx, k.fy, k.cx, k.cy, k.width, k.height, renderer.settings.near_m, renderer.settings.far_m,
                )  # fmt: skip
                colors = sh_to_rgb(renderer.sh[proj.ids], renderer.means[proj.ids], torch.tensor(cam.position_world, dtype=torch.float32))
                # Interleaved with tiled frames, so both see the same machine load.
                ref_runs, tiled_runs = [], []
                for _ in range(ref_frames):
                    tiled_runs.append(measure(lambda: renderer.render(cam)))
                    ref_runs.append(measure(lambda: reference_rasterize(proj, colors, width, height)))
                ref_img = reference_rasterize(proj, colors, width, height).numpy()
            ours = renderer.render(cam).rgb
            ref_wall, ref_cpu = (statistics.median(r[i] for r in ref_runs) for i in range(2))
            tiled_wall, tiled_cpu = (statistics.median(r[i] for r in tiled_runs) for i in range(2))
            entry["reference_overview"] = {
                "frames": ref_frames,
                "wall_s": round(ref_wall, 4),
                "cpu_s": round(ref_cpu, 4),
                "rss_growth_mib": round(max(r[2] for r in ref_runs), 1),
                "tiled_interleaved_wall_s": round(tiled_wall, 4),
                "tiled_interleaved_cpu_s": round(tiled_cpu, 4),
                "speedup_wall": round(ref_wall / tiled_wall, 2),
                "speedup_cpu": round(ref_cpu / tiled_cpu, 2),
                "max_abs_diff": float(np.abs(ref_img - ours).max()),
            }
            print(f"{width}x{height} reference overview: {ref_wall * 1000:.0f} ms wall, {ref_cpu * 1000:.0f} ms CPU; "
                  f"tiled interleaved {tiled_wall * 1000:.0f} ms wall, {tiled_cpu * 1000:.0f} ms CPU "
                  f"→ tiled is {ref_wall / tiled_wall:.1f}× (wall) / {ref_cpu / tiled_cpu:.1f}× (CPU) faster, "
                  f"max |Δ| = {entry['reference_overview']['max_abs_diff']:.2e}")  # fmt: skip
        by_resolution[f"{width}x{height}"] = entry
    return by_resolution


if __name__ == "__main__":
    main()
