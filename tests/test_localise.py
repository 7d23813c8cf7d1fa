"""The localiser (rf.localise): registration target, ground-plane GICP, gate, smoothing, reset.

Measured in the simulator against its ground truth; the long whole-route figures are in
bench/bench_localise.py.
"""

from __future__ import annotations

import hashlib
import math
import threading
import time

import numpy as np
import pytest

from localise_support import SMALL_CAMERA, maze_target
from rf.frames import se2_to_se3
from rf.fusion import FusionConfig, FusionPipeline, LiveCloud, PoseBuffer
from rf.links.base import Odometry
from rf.localise import LocaliseConfig, Localiser, TargetConfig, build_target
from rf.localise.evaluate import DRIFT, MOUNT, fused_frames, run_route
from rf.localise.planar import RobotDelta, apply_at, delta_at, limit
from rf.localise.target import cache_path_for, surface_centres
from rf.scene.gaussians import GaussianScene
from rf.scene.io import save_scene
from rf.sim.config import SimLinkConfig
from rf.sim.world import SimWorld


# ---------------------------------------------------------------------------------- target
def _scene(n: int, rng: np.random.Generator) -> GaussianScene:
    return GaussianScene(
        means=rng.uniform(-1, 1, (n, 3)).astype(np.float32),
        log_scales=np.full((n, 3), math.log(0.01), np.float32),
        quats_wxyz=np.tile(np.array([1, 0, 0, 0], np.float32), (n, 1)),
        opacity_logits=np.full(n, 3.0, np.float32),
        sh_dc=np.zeros((n, 3), np.float32),
        sh_rest=np.zeros((n, 0, 3), np.float32),
    )


def test_target_keeps_only_opaque_small_gaussians() -> None:
    scene = _scene(1000, np.random.default_rng(0))
    scene.opacity_logits[:100] = -3.0  # opacity 0.05: fog
    scene.log_scales[100:200, 0] = math.log(0.5)  # 0.5 m wide: a floater, not a surface
    centres = surface_centres(scene, TargetConfig())
    assert centres.shape == (800, 3)
    np.testing.assert_array_equal(centres, scene.means[200:].astype(np.float64))


def test_target_is_cached_beside_the_scene_file(tmp_path) -> None:
    scene = _scene(5000, np.random.default_rng(1))
    path = tmp_path / "room.ply"
    save_scene(scene, path)
    first = build_target(scene, TargetConfig(), path)
    assert not first.from_cache and cache_path_for(path).is_file()
    again = build_target(scene, TargetConfig(), path)
    assert again.from_cache
    np.testing.assert_allclose(again.points_world, first.points_world, atol=1e-6)  # stored as float32
    assert again.covs.shape == (again.points_world.shape[0], 3, 3)
    other = build_target(scene, TargetConfig(voxel_m=0.06), path)  # other settings: rebuilt
    assert not other.from_cache and other.points_world.shape[0] < first.points_world.shape[0]


def test_maze_target_lies_on_the_maze_surfaces() -> None:
    target = maze_target()
    world = SimWorld(SimLinkConfig(camera={"enabled": False}), MOUNT)
    d = world.geometry.distance_to_surfaces(target.points_world[::10])
    assert target.points_world.shape[0] > 20_000
    assert np.percentile(d, 95) < 0.01  # voxel means of flat discs: on the faces (corners round off)


# ---------------------------------------------------------------------------------- planar algebra
def _longest_gap_s(work) -> float:
    """The most CPU time `work()` (run in this thread) spent between two turns of a 1 ms ticker
    thread: how long it kept the GIL from the ticker, in its own CPU seconds. Wall-clock gaps
    would grow with the machine's load (a GIL holder the OS preempts holds it all the while)."""
    worker_cpu = time.pthread_getcpuclockid(threading.get_ident())
    ticks: list[float] = []
    done = threading.Event()

    def ticker() -> None:
        while not done.is_set():
            ticks.append(time.clock_gettime(worker_cpu))
            time.sleep(0.001)

    thread = threading.Thread(target=ticker)
    start = time.clock_gettime(worker_cpu)
    thread.start()
    work()
    end = time.clock_gettime(worker_cpu)
    done.set()
    thread.join()
    return float(np.max(np.diff([start, *[t for t in ticks if t <= end], end])))


def _busy_without_the_gil(seconds: float) -> None:
    """As busy on the CPU as the queries (so the same competition for it) with the GIL free:
    hashlib releases it while it hashes a large buffer."""
    data = bytes(8 << 20)
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        hashlib.sha256(data).digest()


def test_the_distance_map_answers_exactly_and_lets_other_threads_run() -> None:
    """Change marking queries it on the fusion worker every frame; the search holds the GIL, and a
    long hold held the event loop and the teleop acks (tens of ms a frame).

    Gaps are counted in the querying thread's CPU time, and the ticker's own scheduling delays (a
    loaded 2-core box preempts it for tens of ms) are measured as noise in each round: the same
    ticker while this thread keeps the CPU as busy as long, with the GIL released. The queries must not stretch the longest gap beyond that noise by
    more than 50 ms in the best of three rounds (asked whole, one query held the GIL 0.1-0.3 s:
    every round has that gap, whatever the noise)."""
    from test_localise_gates import target as room_target  # built in a second: the maze's takes long under load

    target = room_target()
    rng = np.random.default_rng(0)
    map_points = target.change_points_world
    queries = map_points[rng.integers(0, len(map_points), 150_000)] + rng.normal(0, 0.03, (150_000, 3))
    distance = target.distance_m(queries)
    sample = rng.integers(0, len(queries), 50)
    brute = np.linalg.norm(queries[sample, None, :] - map_points[None, :, :], axis=2).min(axis=1)
    assert np.allclose(distance[sample], brute)
    rounds = []
    for _ in range(3):
        t0 = time.monotonic()
        querying_s = _longest_gap_s(lambda: target.distance_m(queries))
        elapsed_s = time.monotonic() - t0
        noise_s = _longest_gap_s(lambda: _busy_without_the_gil(elapsed_s))
        rounds.append((querying_s - noise_s, querying_s, noise_s))
    assert min(r[0] for r in rounds) < 0.05, rounds


def test_delta_at_and_apply_at_are_inverse() -> None:
    T_old = se2_to_se3(-1.2, 0.4, 0.3)
    p = np.array([0.5, -0.7])
    delta = RobotDelta(np.array([0.02, -0.01]), 0.015)
    T_new = apply_at(delta, T_old, p)
    back = delta_at(T_new, T_old, p)
    np.testing.assert_allclose(back.d_m, delta.d_m, atol=1e-12)
    assert back.dyaw_rad == pytest.approx(delta.dyaw_rad, abs=1e-12)
    step = limit(RobotDelta(np.array([0.3, 0.4]), -0.5), 0.5, 0.1, 0.05)
    assert step.distance_m == pytest.approx(0.1) and step.dyaw_rad == pytest.approx(-0.05)


# ---------------------------------------------------------------------------------- the route, off vs on
@pytest.mark.parametrize("route", ["A", "C"])
def test_route_with_drift_localised_stays_on_the_map(route: str) -> None:
    """Route A (and its mirror C) for 40 s at study speed with the issue's odometry errors."""
    sim = SimLinkConfig(route=route, odometry=DRIFT, camera=SMALL_CAMERA)
    off = run_route(sim, maze_target(), LocaliseConfig(enabled=False), max_sim_s=40.0)
    on = run_route(sim, maze_target(), LocaliseConfig(), max_sim_s=40.0)
    assert on.frames > 300 and on.goals_reached >= 1
    assert on.pose_error_m.max() < 0.03 and np.degrees(on.yaw_error_rad.max()) < 1.0
    assert np.median(on.point_error_m) < 0.015 and np.percentile(on.point_error_m, 95) < 0.015
    assert on.statuses.get("tracking", 0) > 0.5 * sum(on.statuses.values())
    # Without the localiser the same drive drifts away from the map by several centimetres.
    assert off.pose_error_m.max() > 0.05 and off.pose_error_m.max() > 5 * on.pose_error_m.max()
    assert np.percentile(off.point_error_m, 95) > 3 * np.percentile(on.point_error_m, 95)


# ---------------------------------------------------------------------------------- the gate and smoothing
def _stand(start: tuple[float, float, float], error: tuple[float, float, float], config: LocaliseConfig,
           seconds: float = 10.0):
    """The robot standing at `start` (world x, y, yaw) with odometry drift, the localiser started
    `error` (world dx, dy, dyaw) off; yields per frame (registration, twin pose, true pose)."""
    world = SimWorld(SimLinkConfig(start_pose={"x_m": start[0], "y_m": start[1], "yaw_rad": start[2]},
                                   odometry=DRIFT, camera=SMALL_CAMERA), MOUNT)
    poses = PoseBuffer()
    localiser = Localiser(config, maze_target(), se2_to_se3(*error) @ world.T_world_odom, MOUNT, poses)
    pipeline = FusionPipeline(FusionConfig(max_points=60_000), MOUNT, localiser.T_world_odom, poses)
    out = []
    for frame, cloud in fused_frames(world, poses, pipeline, seconds):
        result = localiser.process(cloud)
        out.append((result, localiser.T_world_odom() @ poses.pose_at(frame.stamp_s), world.true_pose()))
    return localiser, out


# Facing a single flat wall 0.5 m from the camera: the maze's north wall (normal y), the room's east
# and west walls (normal x), the robot started 5 cm off along the wall (either way) and 2 cm off
# across it (away from it: the maze wall is 5 cm thick and its far face is in the map too).
WALLS = {
    "maze north wall, +x error": ((0.0, 0.52, math.pi / 2), (0.05, -0.02, 0.0), 0),
    "maze north wall, -x error": ((0.0, 0.52, math.pi / 2), (-0.05, -0.02, 0.0), 0),
    "room east wall, +y error": ((1.27, 0.0, 0.0), (0.02, 0.05, 0.0), 1),
    "room west wall, -y error": ((-1.27, 0.0, math.pi), (-0.02, -0.05, 0.0), 1),
}


@pytest.mark.parametrize("case", list(WALLS), ids=list(WALLS))
def test_blank_wall_is_degenerate_and_never_jumps_along_it(case: str) -> None:
    start, error, along = WALLS[case]
    across = 1 - along
    _, frames = _stand(start, error, LocaliseConfig())
    statuses = [r.status for r, _, _ in frames if r is not None]
    assert statuses.count("degenerate") >= 0.9 * len(statuses) and len(statuses) >= 80
    err = np.array([(T.translation() - truth.translation())[:2] for _, T, truth in frames])  # (F, 2)
    # Along the wall the twin stays exactly where odometry put it (the error there is unobservable) ...
    assert np.abs(err[:, along] - error[along]).max() < 0.005
    # ... while across it the registration does correct.
    assert abs(err[-1, across]) < 0.005


def test_shown_correction_moves_at_a_bounded_rate() -> None:
    """Started 6 cm off (towards the walls it sees), the twin glides back: never faster than max_rate_mps."""
    config = LocaliseConfig()
    localiser, frames = _stand((-1.5, 0.7, 0.0), (0.06, 0.0, 0.0), config, seconds=4.0)
    registered = [(r.stamp_s, T.translation()[:2]) for r, T, _ in frames if r is not None]
    stamps = np.array([s for s, _ in registered])
    twin = np.array([xy for _, xy in registered])  # (R, 2) the twin after each registration
    speed = np.hypot(*np.diff(twin, axis=0).T) / np.diff(stamps)
    assert speed.max() <= config.max_rate_mps * 1.01  # 1 cm per 0.1 s frame
    assert speed.max() > 0.5 * config.max_rate_mps  # it did have to glide
    final = frames[-1][1].translation()[:2] - frames[-1][2].translation()[:2]
    assert np.hypot(*final) < 0.01  # and it got there
    assert localiser.state().status == "tracking"


def test_refused_registration_keeps_the_last_good_correction_and_says_lost() -> None:
    poses = PoseBuffer()
    start = se2_to_se3(-1.5, 0.7, 0.0)
    localiser = Localiser(LocaliseConfig(), maze_target(), start, MOUNT, poses)
    poses.add(Odometry(100.0, se2_to_se3(0, 0, 0), 0.0, 0.0))
    poses.add(Odometry(101.0, se2_to_se3(0, 0, 0), 0.0, 0.0))
    rng = np.random.default_rng(3)
    fog = rng.uniform([-1.4, 0.2, 0.3], [-0.4, 1.0, 1.2], (5000, 3)).astype(np.float32)  # not the map
    cloud = LiveCloud(fog, np.zeros((5000, 3), np.uint8), np.zeros(5000, np.uint8), 100.5, 0.0, {}, start @ MOUNT)
    result = localiser.process(cloud)
    assert result.status == "lost" and "fitness" in result.reason
    state = localiser.state()
    assert state.status == "lost" and state.last_good_stamp_s is None
    np.testing.assert_allclose(localiser.T_world_odom().as_matrix(), start.as_matrix())


def test_reset_returns_to_the_start_pose() -> None:
    localiser, _ = _stand((-1.5, 0.7, 0.0), (0.0, 0.1, 0.05), LocaliseConfig(), seconds=2.0)
    assert not np.allclose(localiser.T_world_odom().as_matrix(), localiser.T_start.as_matrix(), atol=1e-3)
    localiser.reset()
    np.testing.assert_allclose(localiser.T_world_odom().as_matrix(), localiser.T_start.as_matrix())
    assert localiser.state().last_good_stamp_s is None


def test_submit_never_waits_for_a_registration() -> None:
    """The worker registers off the caller's thread: submit returns at once, latest wins."""
    world = SimWorld(SimLinkConfig(camera=SMALL_CAMERA), MOUNT)
    poses = PoseBuffer()
    localiser = Localiser(LocaliseConfig(rate_hz=60), maze_target(), world.T_world_odom, MOUNT, poses)
    pipeline = FusionPipeline(FusionConfig(), MOUNT, localiser.T_world_odom, poses)
    clouds = [cloud for _, cloud in fused_frames(world, poses, pipeline, 2.05)]  # 20 frames at 10 Hz
    localiser.start()
    try:
        worst = 0.0
        for cloud in clouds:
            t0 = time.perf_counter()
            localiser.submit(cloud)
            worst = max(worst, time.perf_counter() - t0)
        deadline = time.monotonic() + 10
        while localiser.state().registrations == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        localiser.close()
    assert worst < 0.005
    assert 1 <= localiser.state().registrations <= len(clouds)
    assert localiser.state().status == "tracking"


def test_disabled_localiser_is_off_and_keeps_the_start_pose() -> None:
    start = se2_to_se3(-1.5, 0.7, 0.0)
    localiser = Localiser(LocaliseConfig(enabled=False), maze_target(), start, MOUNT, PoseBuffer())
    assert localiser.state().status == "off"
    np.testing.assert_allclose(localiser.T_world_odom().as_matrix(), start.as_matrix())
