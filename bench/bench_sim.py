"""Benchmark: the simulator's RGB-D camera and its CPU share.

- Frame time (depth + colour) of `SimCamera.render` at 1280×720 and 640×360 from poses along study
  route A, for the fast level-camera renderer (the robot's case) and, as the measured alternative,
  the general per-box 3D slab renderer. Wall time and the rendering thread's CPU time, median of
  several repetitions over the poses. Target: 720p < 15 ms on one core.
- The simulator's CPU share when `SimLink` runs its own threads (physics 100 Hz, odometry 50 Hz,
  camera at 30 Hz) for a few seconds: process CPU seconds / wall seconds, and the camera rate it
  actually kept.
- Generating the 200k-Gaussian maze scene.
- The numba kernels' start-up cost in a fresh process with an empty cache directory
  (`NUMBA_CACHE_DIR`): constructing a `SimCamera` (which warms the level kernel up) and one
  `SurfaceTexture.rgb` call, cold (compile + write the cache) then warm (load it), median of runs.

The dev machine has 2 cores shared with other engineers' jobs; load averages are recorded with the
figures, which move by 2x or more with the load.

    .venv/bin/python bench/bench_sim.py [--reps 5] [--link-seconds 4]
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
import threading
import time

import numpy as np

from rf.frames import camera_mount, se2_to_se3
from rf.links.base import VelocityCommand
from rf.sim.camera import SimCamera
from rf.sim.config import SimCameraConfig, SimLinkConfig
from rf.sim.driver import goal_command
from rf.sim.link import SimLink
from rf.sim.maze import load_maze
from rf.sim.maze_scene import build_maze_scene
from rf.sim.world import SimWorld

MOUNT = camera_mount(0.08, 0.0, 0.16)
RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "sim.json"


def route_poses(n: int) -> list:
    """`n` camera poses spread along route A, driven by the scripted driver."""
    world = SimWorld(SimLinkConfig(camera={"enabled": False}), MOUNT)
    poses = []
    for step in range(2300):
        world.command(*goal_command(world))
        world.step(0.01)
        if step % (2300 // n) == 0:
            poses.append(se2_to_se3(*world.true_pose_2d()) @ MOUNT)
    return poses[:n]


def time_renderer(render, poses, reps: int) -> dict:
    walls, cpus = [], []
    for _ in range(reps):
        for T in poses:
            w0, c0 = time.perf_counter(), time.thread_time()
            render(T)
            cpus.append(time.thread_time() - c0)
            walls.append(time.perf_counter() - w0)
    return {
        "wall_ms_median": 1e3 * statistics.median(walls),
        "cpu_ms_median": 1e3 * statistics.median(cpus),
        "cpu_ms_min": 1e3 * min(cpus),
        "samples": len(walls),
    }


def link_cpu_share(width: int, height: int, seconds: float) -> dict:
    config = SimLinkConfig(camera={"width": width, "height": height, "rate_hz": 30.0})
    link = SimLink(config, MOUNT)
    counts = {"rgbd": 0, "odometry": 0}
    lock = threading.Lock()

    def counter(name):
        def listener(_msg):
            with lock:
                counts[name] += 1

        return listener

    link.rgbd.subscribe(counter("rgbd"))
    link.odometry.subscribe(counter("odometry"))
    link.start()
    link.send_velocity(VelocityCommand(0.1, 0.4))
    time.sleep(0.5)  # warm up
    with lock:
        base = dict(counts)
    w0, c0 = time.perf_counter(), time.process_time()
    time.sleep(seconds)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    with lock:
        got = {k: counts[k] - base[k] for k in counts}
    link.close()
    return {
        "resolution": f"{width}x{height}",
        "cpu_share_of_one_core": cpu / wall,
        "camera_hz_kept": got["rgbd"] / wall,
        "odometry_hz_kept": got["odometry"] / wall,
        "seconds": wall,
    }


_JIT_PROBE = """
import time
t0 = time.perf_counter()
import numpy as np
from rf.sim.camera import SimCamera
from rf.sim.config import SimCameraConfig
from rf.sim.geometry import build_geometry
from rf.sim.maze import load_maze
from rf.sim.texture import SurfaceTexture
g = build_geometry(load_maze())
texture = SurfaceTexture(g)
t1 = time.perf_counter()
SimCamera(g, texture, SimCameraConfig().intrinsics())
t2 = time.perf_counter()
texture.rgb(np.zeros(1, np.int64), np.zeros(1), np.zeros(1))
t3 = time.perf_counter()
print(t2 - t1, t3 - t2)
"""


def jit_start_up(reps: int) -> dict:
    """Seconds a fresh process spends in the kernels' compile (cold) or cache load (warm)."""
    runs: dict = {"cold": [], "warm": []}
    for _ in range(reps):
        with tempfile.TemporaryDirectory() as cache:
            env = {**os.environ, "NUMBA_CACHE_DIR": cache}
            for kind in ("cold", "warm"):
                out = subprocess.run(
                    [sys.executable, "-c", _JIT_PROBE],
                    env=env,
                    cwd=RESULTS.parents[2],
                    check=True,
                    capture_output=True,
                    text=True,
                )
                runs[kind].append([float(x) for x in out.stdout.split()])
    return {
        f"{kind}_{what}_s_median": statistics.median(r[i] for r in runs[kind])
        for kind in runs
        for i, what in enumerate(("camera_construction", "texture_rgb_first_call"))
    } | {"runs": reps}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--link-seconds", type=float, default=4.0)
    args = parser.parse_args()

    load_before = os.getloadavg()
    maze = load_maze()
    world = SimWorld(SimLinkConfig(camera={"enabled": False}), MOUNT, maze=maze)
    poses = route_poses(8)
    results: dict = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "numpy": np.__version__}}
    frames = {}
    for width, height in ((1280, 720), (640, 360)):
        cam = SimCamera(world.geometry, world.texture, SimCameraConfig(width=width, height=height).intrinsics())
        cam.render(poses[0])  # warm-up
        fast = time_renderer(cam.render, poses, args.reps)
        general = time_renderer(cam._render_general, poses[:2], 1)
        frames[f"{width}x{height}"] = {
            "level_renderer": fast,
            "general_renderer": general,
            "speedup_level_vs_general_cpu": general["cpu_ms_median"] / fast["cpu_ms_median"],
        }
        print(
            f"{width}x{height}: level renderer {fast['wall_ms_median']:.1f} ms wall / {fast['cpu_ms_median']:.1f} ms CPU "
            f"(min {fast['cpu_ms_min']:.1f}); general {general['cpu_ms_median']:.0f} ms CPU "
            f"({frames[f'{width}x{height}']['speedup_level_vs_general_cpu']:.1f}x slower)"
        )
    results["frame_time"] = frames
    results["target_720p_ms"] = 15.0
    results["meets_720p_target_cpu_median"] = frames["1280x720"]["level_renderer"]["cpu_ms_median"] < 15.0

    results["link"] = [link_cpu_share(w, h, args.link_seconds) for w, h in ((1280, 720), (640, 360))]
    for r in results["link"]:
        print(
            f"SimLink at {r['resolution']}, 30 Hz asked: {r['cpu_share_of_one_core']:.0%} of one core, "
            f"camera kept {r['camera_hz_kept']:.1f} Hz, odometry {r['odometry_hz_kept']:.1f} Hz"
        )

    t0 = time.perf_counter()
    scene = build_maze_scene(maze, 200_000, seed=0)
    results["scene_200k_build_s"] = time.perf_counter() - t0
    print(f"maze scene: {scene.count} Gaussians in {results['scene_200k_build_s']:.2f} s")

    results["jit"] = jit_start_up(3)
    j = results["jit"]
    print(
        f"numba start-up: SimCamera() {j['cold_camera_construction_s_median']:.2f} s cold / "
        f"{j['warm_camera_construction_s_median']:.3f} s warm cache; first texture.rgb "
        f"{j['cold_texture_rgb_first_call_s_median']:.2f} s / {j['warm_texture_rgb_first_call_s_median']:.3f} s"
    )

    results["load_average_before_after"] = [load_before, os.getloadavg()]
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2))
    print(f"load average before {load_before[0]:.1f}, after {os.getloadavg()[0]:.1f}; wrote {RESULTS}")


if __name__ == "__main__":
    main()
