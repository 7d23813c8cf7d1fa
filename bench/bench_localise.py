"""Benchmark: the localiser (rf.localise) in the simulator, off vs on, and what it costs.

- Routes A–D driven end to end at the study's speed (0.05 m/s, 0.5 rad/s) by the scripted driver
  with the issue's odometry errors (linear scale 5 %, angular scale 3 %, gyro bias 0.002 rad/s,
  noise on), in the world of configs/sim_maze.yaml (a chair in the west passage and a crate moved
  at 60 s, neither in the splats): the twin's pose error against the simulator's truth and the
  median distance of each frame's live points to the true surfaces, localisation off vs on; the
  precision and recall of "new" points on the extra boxes and the false-positive share on the rest.
  Camera 320 × 180 at 10 Hz (the registration thins every frame to 5 cm voxels anyway).
- A blank wall: the robot facing the maze's north wall at 0.5 m for 10 s, started 5 cm off along
  it and 2 cm across: status counts and how far the twin moved along the wall, gate on vs off.
- Cost, on the 2-core dev machine: registration time per 1280 × 720 frame along route A, against
  the named baseline of fusing that same frame (FusionPipeline.fuse), and against the 33 ms frame
  period at 30 Hz (the localiser registers at most `rate_hz` = 10 per second); change marking per
  720p cloud; building the target for the 200k maze and for a 727k-Gaussian maze scene read from a
  PLY, cold and from the cache beside the file.

    .venv/bin/python bench/bench_localise.py [--routes A B C D] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import statistics
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parent.parent

from rf.config import load_config  # noqa: E402
from rf.frames import se2_to_se3  # noqa: E402
from rf.fusion import FusionConfig, FusionPipeline, PoseBuffer  # noqa: E402
from rf.localise import ChangeMarker, LocaliseConfig, Localiser, TargetConfig, build_target  # noqa: E402
from rf.localise.evaluate import DRIFT, MOUNT, fused_frames, run_route  # noqa: E402
from rf.scene.io import load_scene, save_scene  # noqa: E402
from rf.sim.config import SimLinkConfig  # noqa: E402
from rf.sim.driver import goal_command  # noqa: E402
from rf.sim.maze import load_maze  # noqa: E402
from rf.sim.maze_scene import build_maze_scene  # noqa: E402
from rf.sim.world import SimWorld  # noqa: E402

RESULTS = REPO / "bench" / "results" / "localise.json"
CAMERA = {"width": 320, "height": 180, "rate_hz": 10, "depth_noise_m_at_1m": 0.002}


def routes(target, names: list[str], max_sim_s: float) -> dict:
    app = load_config(REPO / "configs" / "sim_maze.yaml")
    out = {}
    for name in names:
        sim = app.link.model_copy(update={"route": name, "maze": "maze.yaml", "odometry": app.link.odometry,
                                          "camera": app.link.camera.model_copy(update=CAMERA)})
        row = {}
        for on in (False, True):
            t0 = time.perf_counter()
            r = run_route(sim, target, LocaliseConfig(enabled=on), max_sim_s=max_sim_s, measure_changes=on)
            row["on" if on else "off"] = {**r.summary(), "wall_s": time.perf_counter() - t0}
        out[name] = row
        off, on = row["off"], row["on"]
        print(f"route {name}: pose error max {off['pose_error_cm']['max']:.1f} cm off -> {on['pose_error_cm']['max']:.2f} cm on, "
              f"yaw max {off['yaw_error_deg']['max']:.2f} deg -> {on['yaw_error_deg']['max']:.2f} deg, "
              f"point error median {off['point_error_cm']['median']:.2f} -> {on['point_error_cm']['median']:.2f} cm "
              f"(p95 {off['point_error_cm']['p95']:.2f} -> {on['point_error_cm']['p95']:.2f}), goals {on['goals_reached']}, "
              f"statuses {on['statuses']}, changes {on.get('changes')}")
    return out


def blank_wall(target) -> dict:
    out = {}
    for gate, min_information in (("on", LocaliseConfig().min_information), ("off", 0.0)):
        world = SimWorld(SimLinkConfig(start_pose={"x_m": 0.0, "y_m": 0.52, "yaw_rad": math.pi / 2}, odometry=DRIFT,
                                       camera=CAMERA), MOUNT)
        poses = PoseBuffer()
        loc = Localiser(LocaliseConfig(min_information=min_information), target,
                        se2_to_se3(0.05, -0.02, 0.0) @ world.T_world_odom, MOUNT, poses)
        pipe = FusionPipeline(FusionConfig(max_points=60_000), MOUNT, loc.T_world_odom, poses)
        statuses, along, across = {}, [], []
        for frame, cloud in fused_frames(world, poses, pipe, 10.0):
            r = loc.process(cloud)
            if r is not None:
                statuses[r.status] = statuses.get(r.status, 0) + 1
            e = (loc.T_world_odom() @ poses.pose_at(frame.stamp_s)).translation() - world.true_pose().translation()
            along.append(e[0])
            across.append(e[1])
        out[gate] = {"statuses": statuses, "along_wall_moved_mm": float(np.abs(np.array(along) - 0.05).max() * 1e3),
                     "across_wall_final_error_mm": float(abs(across[-1]) * 1e3)}
        print(f"blank wall, gate {gate}: {statuses}, moved along the wall by up to {out[gate]['along_wall_moved_mm']:.1f} mm, "
              f"across error at the end {out[gate]['across_wall_final_error_mm']:.1f} mm")
    return out


def cost(target, frames: int) -> dict:
    """Registration and change marking per 1280 x 720 frame along route A, against fusing it."""
    world = SimWorld(SimLinkConfig(odometry=DRIFT, camera={"rate_hz": 30}), MOUNT)
    poses = PoseBuffer()
    loc = Localiser(LocaliseConfig(), target, world.T_world_odom, MOUNT, poses)
    pipe = FusionPipeline(FusionConfig(max_points=60_000), MOUNT, loc.T_world_odom, poses)
    marker = ChangeMarker(target, LocaliseConfig().changes)
    fuse_s, reg_s, mark_s, points = [], [], [], []

    def drive(world: SimWorld) -> bool:
        world.command(*goal_command(world, 0.2, 1.0))
        return len(reg_s) < frames

    for i, (frame, _) in enumerate(fused_frames(world, poses, pipe, 400.0, drive)):
        if i % 3:  # every third frame: 10 registrations per simulated second
            continue
        t0 = time.perf_counter()
        cloud = pipe.fuse(frame)  # timed again: the baseline
        t1 = time.perf_counter()
        r = loc.process(cloud)
        t2 = time.perf_counter()
        marker.mark(cloud)
        t3 = time.perf_counter()
        if r is not None:
            fuse_s.append(t1 - t0)
            reg_s.append(t2 - t1)
            mark_s.append(t3 - t2)
            points.append(len(cloud))
    med = statistics.median
    out = {
        "frames": len(reg_s),
        "fused_points_median": med(points),
        "fuse_ms_median": med(fuse_s) * 1e3,
        "registration_ms_median": med(reg_s) * 1e3,
        "registration_ms_p95": float(np.percentile(reg_s, 95)) * 1e3,
        "registration_over_fuse": med(reg_s) / med(fuse_s),
        "registration_over_30hz_period": med(reg_s) / (1 / 30),
        "change_marking_ms_median": med(mark_s) * 1e3,
        "change_marking_over_fuse": med(mark_s) / med(fuse_s),
    }
    print(f"720p frames ({out['fused_points_median']:.0f} fused points): fuse {out['fuse_ms_median']:.1f} ms, "
          f"registration {out['registration_ms_median']:.1f} ms (p95 {out['registration_ms_p95']:.1f}; "
          f"{out['registration_over_fuse']:.2f}x the fusion, {out['registration_over_30hz_period']:.2f} of a 30 Hz period), "
          f"change marking {out['change_marking_ms_median']:.1f} ms ({out['change_marking_over_fuse']:.2f}x the fusion)")
    return out


def target_build(scene_200k) -> dict:
    out = {}
    t0 = time.perf_counter()
    target = build_target(scene_200k, TargetConfig())
    out["maze_200k_s"] = time.perf_counter() - t0
    out["maze_200k_points"] = int(target.points_world.shape[0])
    big = build_maze_scene(load_maze(), 727_000, seed=1)
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "maze-727k.ply"
        save_scene(big, path)
        scene = load_scene(path)
        t0 = time.perf_counter()
        cold = build_target(scene, TargetConfig(), path)
        out["scene_727k_cold_s"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        warm = build_target(scene, TargetConfig(), path)
        out["scene_727k_cached_s"] = time.perf_counter() - t0
        assert warm.from_cache and not cold.from_cache
        out["scene_727k_points"] = int(cold.points_world.shape[0])
        out["cached_over_cold"] = out["scene_727k_cached_s"] / out["scene_727k_cold_s"]
    print(f"target: 200k maze {out['maze_200k_s']:.2f} s ({out['maze_200k_points']} points); 727k PLY cold "
          f"{out['scene_727k_cold_s']:.2f} s, cached {out['scene_727k_cached_s']:.2f} s ({out['cached_over_cold']:.2f}x)")
    return target, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--routes", nargs="*", default=["A", "B", "C", "D"])
    parser.add_argument("--quick", action="store_true", help="40 s of each route, 20 cost frames")
    parser.add_argument("--cost-only", action="store_true",
                        help="re-measure the 720p cost and the target build only (a quieter moment), into the existing results")
    args = parser.parse_args()
    load_before = os.getloadavg()
    scene = build_maze_scene(load_maze(), 200_000, seed=0)
    target, build = target_build(scene)
    if args.cost_only:
        results = json.loads(RESULTS.read_text())
        results["target_build"] = build
        results["cost_720p"] = {**cost(target, 60), "load_average_before_after": [load_before, os.getloadavg()]}
        RESULTS.write_text(json.dumps(results, indent=2))
        print(f"updated {RESULTS}")
        return
    results = {
        "machine": {"cpus": os.cpu_count(), "load_average_before": load_before},
        "target_build": build,
        "cost_720p": cost(target, 20 if args.quick else 60),
        "blank_wall": blank_wall(target),
        "routes": routes(target, args.routes, 40.0 if args.quick else 400.0),
    }
    results["machine"]["load_average_after"] = os.getloadavg()
    RESULTS.write_text(json.dumps(results, indent=2))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
