"""The registration target: the splat map as surface points with covariances, built once.

From the registered `GaussianScene` (world frame) keep the centres of opaque, small Gaussians
(surfaces, not fog or floaters), thin them on a voxel grid and estimate each point's covariance
from its neighbours (small_gicp), with a KD-tree for GICP's correspondences. A finer copy (1 cm)
with its own KD-tree answers "how far is this live point from the map" for change highlighting.
small_gicp's search holds the GIL, so it is asked in chunks of `DISTANCE_CHUNK_POINTS`: whole, a
720p frame's query held it ~13 ms at a time on the fusion worker, and the event loop and the
teleop acks waited (over half the GIL's time with a 727k scene). scipy's cKDTree releases the
GIL but took twice as long (23.6 against 11.9 ms a frame, bench_localise).

`build_target(scene, cfg, cache_path)` stores the thinned points in an .npz beside the scene file
(keyed by the file's size and time, the scene transform and the target settings), so a restart
skips the filtering and thinning; covariances and trees are rebuilt (fast) from the cached points.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import pathlib
import time

import numpy as np
import small_gicp

from rf.localise.config import TargetConfig
from rf.scene.gaussians import GaussianScene

log = logging.getLogger(__name__)

CHANGE_VOXEL_M = 0.01  # the distance map's grid: well under the 5 cm change threshold
DISTANCE_CHUNK_POINTS = 8192  # ~2.5 ms of small_gicp's search, GIL held; other threads run between


@dataclasses.dataclass(frozen=True)
class RegistrationTarget:
    """points_world: (N, 3) float64 thinned surface points; covs: (N, 3, 3) their covariances
    (small_gicp's, plane-like); cloud/tree: small_gicp's view of them.

    change_points_world: (M, 3) float64 on a 1 cm grid; change_tree: their KD-tree.
    """

    points_world: np.ndarray
    covs: np.ndarray
    cloud: small_gicp.PointCloud
    tree: small_gicp.KdTree
    change_points_world: np.ndarray
    change_tree: small_gicp.KdTree
    build_s: float
    from_cache: bool

    def distance_m(self, points_world: np.ndarray, threads: int = 1) -> np.ndarray:
        """(N, 3) world points → (N,) float64 distance to the nearest map point (1 cm grid), metres."""
        points = np.asarray(points_world, dtype=np.float64)
        sq = np.empty(points.shape[0])  # (N,) squared metres
        for start in range(0, points.shape[0], DISTANCE_CHUNK_POINTS):
            chunk = slice(start, start + DISTANCE_CHUNK_POINTS)
            _, sq[chunk] = self.change_tree.batch_nearest_neighbor_search(points[chunk], num_threads=threads)
        return np.sqrt(sq)


def surface_centres(scene: GaussianScene, cfg: TargetConfig) -> np.ndarray:
    """(K, 3) float64 centres of the Gaussians opaque and small enough to stand for a surface."""
    opacity = 1.0 / (1.0 + np.exp(-scene.opacity_logits.astype(np.float64)))  # (N,)
    largest = np.exp(scene.log_scales.astype(np.float64).max(axis=1))  # (N,) metres
    keep = (opacity >= cfg.min_opacity) & (largest <= cfg.max_scale_m) & np.isfinite(scene.means).all(axis=1)
    return scene.means[keep].astype(np.float64)


def _thin(points: np.ndarray, voxel_m: float) -> np.ndarray:
    """(N, 3) → (M, 3) float64, one point (the mean) per voxel."""
    return np.asarray(small_gicp.voxelgrid_sampling(points, voxel_m, 1).points())[:, :3].copy()


def _cache_key(scene_path: pathlib.Path, T_world_scene: object, cfg: TargetConfig) -> str:
    stat = scene_path.stat()
    text = json.dumps([str(scene_path.resolve()), stat.st_size, stat.st_mtime_ns, repr(T_world_scene),
                       cfg.model_dump(), CHANGE_VOXEL_M])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def cache_path_for(scene_path: pathlib.Path) -> pathlib.Path:
    """Where the target of the scene file `scene_path` is cached: beside it."""
    return scene_path.with_name(scene_path.name + ".rf-target.npz")


def _load_cache(path: pathlib.Path, key: str) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        with np.load(path) as data:
            if str(data["key"]) != key:
                return None
            return data["points"].astype(np.float64), data["change_points"].astype(np.float64)
    except (OSError, KeyError, ValueError):
        return None


def _save_cache(path: pathlib.Path, key: str, points: np.ndarray, change_points: np.ndarray) -> None:
    tmp = path.with_name(path.name + f".{os.getpid()}.tmp.npz")
    try:
        np.savez(tmp, key=np.array(key), points=points.astype(np.float32), change_points=change_points.astype(np.float32))
        os.replace(tmp, path)
    except OSError as exc:  # a read-only scene folder: the target is rebuilt next time
        log.warning("cannot cache the registration target at %s: %s", path, exc.strerror)
        tmp.unlink(missing_ok=True)


def build_target(
    scene: GaussianScene,
    cfg: TargetConfig,
    scene_path: pathlib.Path | None = None,
    T_world_scene: object = None,
    threads: int = 1,
) -> RegistrationTarget:
    """The registration target of a registered scene; cached beside `scene_path` when given."""
    t0 = time.perf_counter()
    cached = None
    if scene_path is not None:
        key = _cache_key(scene_path, T_world_scene, cfg)
        cached = _load_cache(cache_path_for(scene_path), key)
    if cached is not None:
        points, change_points = cached
    else:
        centres = surface_centres(scene, cfg)
        if centres.shape[0] < cfg.neighbours:
            raise ValueError(
                f"only {centres.shape[0]} Gaussians have opacity >= {cfg.min_opacity} and scale <= "
                f"{cfg.max_scale_m} m: too few for a registration target"
            )
        points = _thin(centres, cfg.voxel_m)
        change_points = _thin(centres, CHANGE_VOXEL_M)
        if scene_path is not None:
            _save_cache(cache_path_for(scene_path), key, points, change_points)
    cloud = small_gicp.PointCloud(points)
    tree = small_gicp.KdTree(cloud, num_threads=threads)
    small_gicp.estimate_covariances(cloud, tree, num_neighbors=cfg.neighbours, num_threads=threads)
    change_tree = small_gicp.KdTree(change_points, num_threads=threads)
    build_s = time.perf_counter() - t0
    log.info("registration target: %d points (%d for changes) in %.2f s%s", points.shape[0],
             change_points.shape[0], build_s, " (cached)" if cached is not None else "")
    covs = np.ascontiguousarray(np.asarray(cloud.covs())[:, :3, :3])
    return RegistrationTarget(points, covs, cloud, tree, change_points, change_tree, build_s, cached is not None)
