"""Benchmark: the paper's stereo stream — accuracy against the simulator's truth, matching rate,
the whole sim stereo path, and the bytes a pair costs on the uplink.

- Accuracy: the sim renders the ZED Mini–like HD720 pair (63 mm baseline) from the grained maze,
  area-sampled (`camera.stereo.supersample`), JPEG at the shipped quality; `StereoMatcher` matches
  it at 640 x 360 (scale 0.5) and at HD720 (scale 1.0). Error = |stereo depth − exact depth| per
  pixel of the left camera at the matching scale, and point-to-truth (each stereo point to the
  nearest point of the exact cloud). "Wall at 2 m": the left camera facing a room wall square-on
  from 1.8–2.2 m, the pixels whose true depth is within 0.1 m of that (the wall, and the corridor's
  sides where they pass through it), per distance and together (the issue's target: p95 ≤ 2 cm at
  2 m; `bound`: Δz = z² Δd / (fx B), 2 cm is 0.11 px at 640 x 360). Each filter off alone: the
  support check (`min_support` 0), the smoothing (`smooth_radius_px` 0: the pipeline before it);
  80 disparities (`min_depth_m` 0.3); the error sources, each turned back on alone: SGBM's own
  sub-pixel fit (its share of disparities on whole pixels shows the pull), and the point-sampled
  pair (one ray a pixel: the texture aliases). "Corridor": poses in and
  around the maze, by true depth bin. For comparison, OpenCV's block matcher (`StereoBM`).
- Rate at 640 x 360 on this machine's 2 cores: decode (JPEG at half size), SGBM, sub-pixel
  refinement, smoothing, and the whole pair (also with 80 disparities, min_depth_m 0.3), median
  over repetitions interleaved in one loop; named baseline in the same loop: `FusionPipeline.fuse`
  of the raw HD720 depth frame the sim's raw transport sends (the ratio moves less with the load
  than either).
- The whole sim stereo path: `SimLink` (`link.transport: stereo`, its own threads: render pair →
  JPEG → `StereoWorker` → `RgbdFrame`) into a `FusionPipeline` worker, the robot turning on the
  spot; fused clouds per second, pairs matched/superseded, process CPU share; baseline in the same
  run: the raw transport at the same camera rate. The simulated robot's side (rendering two HD720
  views and JPEG-encoding them) shares the 2 cores with the operator's side here.
- Bytes per frame: the JPEG pair (quality 80/90/95; HD720 and the camera's 2x downscale, 640 x
  360) against raw HD720 depth (16UC1, 32FC1) + a JPEG colour image, and Mbit/s at 10/15/30 Hz.

The machine has 2 cores shared with other developers' jobs: load averages are recorded.

    .venv/bin/python bench/bench_stereo.py [--reps 15] [--link-seconds 8]
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import statistics
import sys
import time

import cv2
import numpy as np
import viser.transforms as vtf

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO), str(REPO / "tests")]  # this checkout's project, and the tests' helpers

from rf.frames import camera_mount, se2_to_se3  # noqa: E402
from rf.fusion.camera_model import depth_from_disparity  # noqa: E402
from rf.fusion.config import FusionConfig  # noqa: E402
from rf.fusion.pipeline import FusionPipeline  # noqa: E402
from rf.fusion.pose_buffer import PoseBuffer  # noqa: E402
from rf.fusion.stereo import StereoMatcher, StereoMatcherConfig  # noqa: E402
from rf.links.base import Odometry, VelocityCommand  # noqa: E402
from rf.links.stereo_stream import stereo_frame  # noqa: E402
from rf.sim.camera import SimCamera  # noqa: E402
from rf.sim.config import SimLinkConfig  # noqa: E402
from rf.sim.world import SimWorld  # noqa: E402
from support import sim_into_fusion  # noqa: E402

MOUNT = camera_mount(0.08, 0.0, 0.16)
RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "stereo.json"
CORRIDOR_POSES = [(-1.5, 0.7, 0.0), (0.0, -1.6, 1.2), (-1.6, -1.6, 0.785), (1.6, 0.0, 3.14), (0.5, 1.5, -1.57), (-0.5, 1.6, -0.3)]
DEPTH_BINS_M = [(0.2, 0.5), (0.5, 1.0), (1.0, 1.5), (1.5, 1.75), (1.75, 2.25), (2.25, 2.5)]


WALL_DISTANCES_M = (1.8, 1.9, 2.0, 2.05, 2.1, 2.2)


def wall_pose(world: SimWorld, distance_m: float) -> tuple[float, float, float]:
    """The base where the left camera faces the east room wall square-on from `distance_m`."""
    return (float(world.geometry.room_half_xy[0]) - distance_m - 0.08, 1.45, 0.0)


def truth_at(world: SimWorld, pose_2d, camera) -> np.ndarray:
    return SimCamera(world.geometry, world.texture, camera, 0.1, 2.5).render(se2_to_se3(*pose_2d) @ MOUNT).depth_m


def block_matcher_depth(pair, scale: float) -> np.ndarray:
    """OpenCV's StereoBM on the same decoded pair (same disparity range), depth through the same Q."""
    matcher = StereoMatcher(StereoMatcherConfig(scale=scale))
    colour, grey_r = matcher.decode(pair.left, pair.right)
    cam = pair.camera.scaled(grey_r.shape[1], grey_r.shape[0])
    bm = cv2.StereoBM_create(numDisparities=matcher.num_disparities(cam), blockSize=11)
    bm.setUniquenessRatio(10)
    bm.setSpeckleWindowSize(100)
    bm.setSpeckleRange(2)
    raw = bm.compute(cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY), grey_r)
    disparity = raw.astype(np.float32) / 16.0
    disparity[raw <= 0] = np.nan
    return depth_from_disparity(disparity, cam.Q)


def error_stats(depth: np.ndarray, truth: np.ndarray, select: np.ndarray) -> dict:
    z = depth[select]
    matched = np.isfinite(z)
    err = np.abs(z[matched] - truth[select][matched])
    if err.size == 0:
        return {"pixels": int(select.sum()), "matched_fraction": 0.0}
    return {
        "pixels": int(select.sum()),
        "matched_fraction": round(float(matched.mean()), 4),
        "p50_cm": round(float(np.percentile(err, 50)) * 100, 2),
        "p95_cm": round(float(np.percentile(err, 95)) * 100, 2),
        "over_30cm_fraction": round(float(np.mean(err > 0.3)), 5),
    }


def point_to_truth_m(depth: np.ndarray, truth: np.ndarray, camera, select: np.ndarray) -> np.ndarray:
    """Distance of each selected stereo point (camera frame) to the nearest point of the true cloud
    (the sim's exact depth at the same camera, every pixel): a point put on the wrong side of a depth
    edge but on the surface behind counts as what it is, a point on a surface."""
    from scipy.spatial import cKDTree

    from rf.fusion.camera_model import backproject

    stereo = backproject(np.where(select & np.isfinite(depth), depth, 0).astype(np.float32), camera).reshape(-1, 3)
    true = backproject(truth.astype(np.float32), camera).reshape(-1, 3)
    d, _ = cKDTree(true[true[:, 2] > 0]).query(stereo[stereo[:, 2] > 0])
    return d


def disparity_bound(camera, baseline_m: float, z_m: float = 2.0, dz_m: float = 0.02) -> dict:
    """Δz = z² Δd / (fx B): the disparity error that makes `dz_m` at `z_m`, and SGBM's 1/16 px step in depth there."""
    per_px_m = z_m * z_m / (camera.fx * baseline_m)
    return {"fx_px": round(camera.fx, 2), "baseline_m": baseline_m, "depth_m_per_disparity_px_at_2m": round(per_px_m, 4),
            "disparity_px_for_2cm_at_2m": round(dz_m / per_px_m, 4), "sgbm_step_1_16px_in_cm_at_2m": round(per_px_m / 16 * 100, 2)}


# (name, the sim's stereo world, matcher): the shipped pipeline, each filter off alone, and each error source turned back on alone.
def variants(world: SimWorld, point_sampled: SimWorld) -> list[tuple[str, SimWorld, StereoMatcherConfig]]:
    return [
        ("640x360", world, StereoMatcherConfig(scale=0.5)),
        ("640x360, no support check (min_support 0)", world, StereoMatcherConfig(scale=0.5, min_support=0.0)),
        ("640x360, no smoothing (smooth_radius_px 0: the pipeline before)", world, StereoMatcherConfig(scale=0.5, smooth_radius_px=0)),
        ("640x360, 80 disparities (min_depth_m 0.3)", world, StereoMatcherConfig(scale=0.5, min_depth_m=0.3)),
        ("640x360, SGBM's own sub-pixel (subpixel_iterations 0, no smoothing)", world,
         StereoMatcherConfig(scale=0.5, subpixel_iterations=0, smooth_radius_px=0)),
        ("640x360, point-sampled pair (supersample 1)", point_sampled, StereoMatcherConfig(scale=0.5)),
        ("1280x720", world, StereoMatcherConfig(scale=1.0)),
    ]  # fmt: skip


def accuracy(world: SimWorld, point_sampled: SimWorld) -> dict:
    out: dict = {}
    for name, w, config in variants(world, point_sampled):
        matcher = StereoMatcher(config)
        walls, bm_walls, by_distance, to_truth, integer_near = [], [], {}, [], []
        for distance_m in WALL_DISTANCES_M:
            pose = wall_pose(w, distance_m)
            pair = w.capture_stereo_at(pose, 0.0)
            result = matcher.compute(pair.left, pair.right, pair.camera)
            truth = truth_at(w, pose, result.camera.left)
            wall = np.abs(truth - distance_m) < 0.1
            walls.append((result.depth_m[wall], truth[wall]))
            bm_walls.append((block_matcher_depth(pair, config.scale)[wall], truth[wall]))
            by_distance[f"{distance_m} m"] = error_stats(result.depth_m[wall], truth[wall], np.ones(int(wall.sum()), bool))
            to_truth.append(point_to_truth_m(result.depth_m, truth, result.camera.left, wall))
            d = result.disparity[wall]
            d = d[np.isfinite(d)]
            integer_near.append(np.abs(d - np.round(d)) <= 1 / 32)  # pixel locking: share within 1/32 px of a whole pixel
        corridor: list = []
        bm_corridor: list = []
        for pose in CORRIDOR_POSES:
            pair = w.capture_stereo_at(pose, 0.0)
            result = matcher.compute(pair.left, pair.right, pair.camera)
            truth = truth_at(w, pose, result.camera.left)
            corridor.append((result.depth_m.ravel(), truth.ravel()))
            bm_corridor.append((block_matcher_depth(pair, config.scale).ravel(), truth.ravel()))

        def joined(items):
            return np.concatenate([a for a, _ in items]), np.concatenate([b for _, b in items])

        z, t = joined(walls)
        zb, tb = joined(bm_walls)
        zc, tc = joined(corridor)
        zbc, tbc = joined(bm_corridor)
        pt = np.concatenate(to_truth)
        out[name] = {
            "size": f"{result.camera.left.width}x{result.camera.left.height}",
            "matcher": config.model_dump(),
            "supersample": w.config.camera.stereo.supersample,
            "num_disparities": matcher.num_disparities(result.camera),
            "bound": disparity_bound(result.camera.left, result.camera.baseline_m),
            "wall_2m": error_stats(z, t, np.ones(t.shape, bool)),
            "wall_2m_point_to_truth": {"p50_cm": round(float(np.percentile(pt, 50)) * 100, 2),
                                       "p95_cm": round(float(np.percentile(pt, 95)) * 100, 2)},
            "wall_2m_disparities_on_whole_pixels": round(float(np.mean(np.concatenate(integer_near))), 3),
            "wall_by_distance": by_distance,
            "wall_2m_stereo_bm": error_stats(zb, tb, np.ones(tb.shape, bool)),
            "corridor": {f"{lo}-{hi} m": error_stats(zc, tc, (tc >= lo) & (tc < hi)) for lo, hi in DEPTH_BINS_M},
            "corridor_all": error_stats(zc, tc, tc > 0),
            "corridor_all_stereo_bm": error_stats(zbc, tbc, tbc > 0),
        }
        r = out[name]
        wl = r["wall_2m"]
        print(f"{name}: wall at 1.8-2.2 m depth error p50 {wl['p50_cm']} p95 {wl['p95_cm']} cm, point-to-truth p95 "
              f"{r['wall_2m_point_to_truth']['p95_cm']} cm, matched {wl['matched_fraction']:.2f}, on whole pixels "
              f"{r['wall_2m_disparities_on_whole_pixels']:.2f} (2 cm = {r['bound']['disparity_px_for_2cm_at_2m']} px); corridor p95 "
              f"{r['corridor_all']['p95_cm']} cm matched {r['corridor_all']['matched_fraction']:.2f}")  # fmt: skip
    return out


def rate(world: SimWorld, reps: int) -> dict:
    """Median ms of each stage of the shipped 640 x 360 pipeline, the whole pair with the shipped
    matcher, with 80 disparities (min_depth_m 0.3) and without the smoothing (the pipeline before
    it), and the named baseline, interleaved in one loop so the shared machine's load falls on all
    of them alike."""
    from rf.fusion.stereo import refine_disparity, smooth_disparity

    pair = world.capture_stereo_at(CORRIDOR_POSES[0], 0.0)
    shipped = StereoMatcherConfig(scale=0.5)
    matcher = StereoMatcher(shipped)
    near_03 = StereoMatcher(StereoMatcherConfig(scale=0.5, min_depth_m=0.3))
    before = StereoMatcher(StereoMatcherConfig(scale=0.5, smooth_radius_px=0))  # the pipeline before the smoothing
    colour, grey = matcher.decode(pair.left, pair.right)
    camera = pair.camera.scaled(grey.shape[1], grey.shape[0])
    grey_l = cv2.cvtColor(colour, cv2.COLOR_BGR2GRAY)
    sgbm = matcher._matcher(camera)
    # Baseline: fusing the raw HD720 depth frame the raw transport sends (1 cm voxels).
    raw_world = SimWorld(SimLinkConfig(manual_step=True), MOUNT)
    raw = raw_world.capture_frame_at(CORRIDOR_POSES[0], 1.0)
    poses = PoseBuffer()
    poses.add(Odometry(0.5, vtf.SE3.identity()))
    poses.add(Odometry(1.5, vtf.SE3.identity()))
    pipeline = FusionPipeline(FusionConfig(), MOUNT, raw_world.T_world_odom, poses)
    state: dict = {}

    def sgbm_step():
        raw_d = sgbm.compute(grey_l, grey)
        d = raw_d.astype(np.float32) * np.float32(1 / 16)
        d[raw_d <= 0] = np.nan
        state["d"] = d

    def refine_step():
        state["r"] = refine_disparity(grey_l, grey, state["d"], shipped.subpixel_window_px, shipped.subpixel_iterations)

    stages = {
        "decode": lambda: matcher.decode(pair.left, pair.right),
        "sgbm": sgbm_step,
        "refine": refine_step,
        "smooth": lambda: smooth_disparity(state["r"], shipped.smooth_radius_px, shipped.smooth_tolerance_px, shipped.min_support),
        "match": lambda: matcher.match(colour, grey, pair.camera),
        "pair": lambda: stereo_frame(pair, matcher),
        "pair_min_depth_0.3m": lambda: stereo_frame(pair, near_03),
        "pair_no_smoothing": lambda: stereo_frame(pair, before),
        "raw_fuse": lambda: pipeline.fuse(raw),
    }
    times: dict = {name: [] for name in stages}
    for step in stages.values():  # warm: matcher buffers, numba
        step()
    for _ in range(reps):
        for name, step in stages.items():
            t0 = time.perf_counter()
            step()
            times[name].append(time.perf_counter() - t0)
    ms = {k: round(statistics.median(v) * 1000, 2) for k, v in times.items()}
    out = {
        "cv2_threads": cv2.getNumThreads(),
        "num_disparities": {"shipped": matcher.num_disparities(camera), "min_depth_0.3m": near_03.num_disparities(camera)},
        "median_ms": ms,
        "pair_hz": round(1000 / ms["pair"], 1),
        "pair_min_depth_0.3m_hz": round(1000 / ms["pair_min_depth_0.3m"], 1),
        "pair_no_smoothing_hz": round(1000 / ms["pair_no_smoothing"], 1),
        "pair_over_raw_fuse_ratio": round(ms["pair"] / ms["raw_fuse"], 2),
        "sgbm_share_of_match": round(ms["sgbm"] / ms["match"], 2),
    }
    print(f"640x360 pair: {ms['pair']} ms ({out['pair_hz']} Hz) = decode {ms['decode']} + match {ms['match']} (SGBM {ms['sgbm']}, "
          f"refinement {ms['refine']}, smoothing {ms['smooth']}); with 80 disparities (0.3 m) {ms['pair_min_depth_0.3m']} ms "
          f"({out['pair_min_depth_0.3m_hz']} Hz); without the smoothing {ms['pair_no_smoothing']} ms; baseline raw HD720 fuse {ms['raw_fuse']} ms; ratio {out['pair_over_raw_fuse_ratio']}")  # fmt: skip
    return out


def whole_path(seconds: float, rate_hz: float, transport: str = "stereo") -> dict:
    config = SimLinkConfig(transport=transport, camera={"rate_hz": rate_hz})
    cpu0, t0 = time.process_time(), time.monotonic()
    with sim_into_fusion(config, MOUNT) as (link, _, clouds):
        end = t0 + seconds
        while time.monotonic() < end:
            link.send_velocity(VelocityCommand(0.0, 0.3))
            time.sleep(0.05)
        cpu, wall = time.process_time() - cpu0, time.monotonic() - t0
    stamps = [cloud.stamp_s for cloud in clouds]
    steady = [s for s in stamps if s >= stamps[0] + 1.0] if stamps else []
    hz = (len(steady) - 1) / (steady[-1] - steady[0]) if len(steady) > 2 else 0.0
    out = {"transport": transport, "camera_rate_hz": rate_hz, "seconds": round(wall, 1), "fused_hz": round(hz, 1),
           "process_cpu_share": round(cpu / wall, 2)}  # fmt: skip
    if link.stereo is not None:
        stats = link.stereo.stats
        out.update(pairs_submitted=stats.submitted, pairs_matched=stats.matched, pairs_superseded=stats.superseded,
                   last_match_ms=round((stats.last_match_s or 0) * 1000, 1))  # fmt: skip
    print(f"sim {transport} path at {rate_hz} Hz: fused {out['fused_hz']} Hz, CPU {out['process_cpu_share']} cores"
          + (f", pairs matched {out['pairs_matched']}/{out['pairs_submitted']}" if link.stereo is not None else ""))  # fmt: skip
    return out


def bytes_per_frame(world: SimWorld) -> dict:
    cam = world.camera.camera
    out: dict = {"image": f"{cam.width}x{cam.height}"}
    views = [image for pose in CORRIDOR_POSES for image in world.stereo_images(pose)]  # BGR, as the camera sends them
    half = [cv2.resize(v, (cam.width // 2, cam.height // 2), interpolation=cv2.INTER_AREA) for v in views]
    for quality in (80, 90, 95):
        for name, images in (("", views), ("_half", half)):  # HD720, and the camera's 2x downscale (640 x 360)
            sizes = [len(cv2.imencode(".jpg", np.ascontiguousarray(v), [cv2.IMWRITE_JPEG_QUALITY, quality])[1]) for v in images]
            out[f"jpeg_pair{name}_q{quality}_bytes"] = int(2 * statistics.mean(sizes))
    colour_jpeg = out["jpeg_pair_q90_bytes"] // 2
    out["raw_16uc1_depth_plus_jpeg_colour_bytes"] = cam.width * cam.height * 2 + colour_jpeg
    out["raw_32fc1_depth_plus_jpeg_colour_bytes"] = cam.width * cam.height * 4 + colour_jpeg
    out["mbit_s"] = {
        f"{hz} Hz": {k: round(v * 8 * hz / 1e6, 1) for k, v in out.items() if k.endswith("_bytes")} for hz in (10, 15, 30)
    }
    print(f"bytes a frame: JPEG pair q90 {out['jpeg_pair_q90_bytes']} (640x360: {out['jpeg_pair_half_q90_bytes']}), raw 16UC1 + JPEG colour "
          f"{out['raw_16uc1_depth_plus_jpeg_colour_bytes']} ({out['raw_16uc1_depth_plus_jpeg_colour_bytes'] / out['jpeg_pair_q90_bytes']:.1f}x)")  # fmt: skip
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=15)
    parser.add_argument("--link-seconds", type=float, default=8.0)
    args = parser.parse_args()
    load_before = os.getloadavg()
    world = SimWorld(SimLinkConfig(manual_step=True, transport="stereo"), MOUNT)
    point_sampled = SimWorld(SimLinkConfig(manual_step=True, transport="stereo", camera={"stereo": {"supersample": 1}}), MOUNT)
    results: dict = {"machine": platform.platform(), "cpus": os.cpu_count(), "load_average_before": load_before}
    results["accuracy"] = accuracy(world, point_sampled)
    results["rate_640x360"] = rate(world, args.reps)
    results["bytes"] = bytes_per_frame(world)
    # Baseline in the same run: the raw transport (exact HD720 depth, no matching) at the same rate.
    results["sim_path"] = [whole_path(args.link_seconds, 15.0, "raw"), whole_path(args.link_seconds, 15.0), whole_path(args.link_seconds, 30.0)]
    results["sim_path_stereo_over_raw_fused_hz"] = round(results["sim_path"][1]["fused_hz"] / max(results["sim_path"][0]["fused_hz"], 1e-9), 2)
    results["load_average_after"] = os.getloadavg()
    print(f"load average before {load_before}, after {results['load_average_after']}")
    RESULTS.write_text(json.dumps(results, indent=2))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
