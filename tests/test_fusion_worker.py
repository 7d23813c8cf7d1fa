"""The fusion worker: the pose-wait queue, dropping with reasons, latest wins, thread safety."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.frames import se2_to_se3
from rf.fusion import FusionConfig, FusionPipeline, LiveCloud, PoseBuffer, pipeline
from rf.frames import camera_mount
from rf.links.base import Odometry, RgbdFrame, VelocityCommand
from rf.sim.config import SimLinkConfig
from support import sim_into_fusion, wait_for

MOUNT = camera_mount(0.08, 0.0, 0.16)
CAM = PinholeCamera(30.0, 30.0, 15.5, 11.5, 32, 24)
DEPTH = np.full((24, 32), 1500, np.uint16)


def frame(stamp: float, tracked: bool = False) -> RgbdFrame:
    return RgbdFrame(stamp, DEPTH, 0.001, CAM, T_world_camera=vtf.SE3.identity() if tracked else None)


def make(wait_s: float = 0.1) -> tuple[FusionPipeline, PoseBuffer, list[LiveCloud]]:
    poses = PoseBuffer(history_s=5.0)
    pipe = FusionPipeline(FusionConfig(wait_for_pose_s=wait_s), vtf.SE3.identity(), vtf.SE3.identity(), poses)
    got: list[LiveCloud] = []
    pipe.clouds.subscribe(got.append)
    return pipe, poses, got


def test_worker_waits_for_odometry_then_fuses() -> None:
    pipe, poses, got = make(wait_s=2.0)
    pipe.start()
    try:
        poses.add(Odometry(100.0, se2_to_se3(0.0, 0.0, 0.0)))
        pipe.submit(frame(100.5))  # odometry for 100.5 is not there yet
        time.sleep(0.05)
        assert got == []
        poses.add(Odometry(101.0, se2_to_se3(1.0, 0.0, 0.0)))  # ...now it is
        assert wait_for(lambda: len(got) == 1)
        assert got[0].stamp_s == 100.5
        assert np.allclose(got[0].T_world_camera.translation(), [0.5, 0.0, 0.0])
        assert threading.current_thread().name != "fusion-worker"
    finally:
        pipe.close()
    assert pipe.stats.fused == 1 and pipe.stats.dropped == {}


def test_worker_drops_with_reasons_after_waiting() -> None:
    pipe, poses, got = make(wait_s=0.05)
    pipe.start()
    try:
        for k in range(3):
            poses.add(Odometry(10.0 + 0.1 * k, se2_to_se3(0.0, 0.0, 0.0)))
        pipe.submit(frame(11.0))  # odometry never arrives
        assert wait_for(lambda: pipe.stats.dropped.get("pose_not_yet") == 1)
        pipe.submit(frame(1.0))  # far older than the history
        assert wait_for(lambda: pipe.stats.dropped.get("pose_too_old") == 1)
        pipe.submit(frame(10.15))
        assert wait_for(lambda: len(got) == 1)
    finally:
        pipe.close()
    s = pipe.stats
    assert (s.frames_in, s.fused, s.superseded) == (3, 1, 0)
    assert s.dropped == {"pose_not_yet": 1, "pose_too_old": 1}
    assert s.last_points == len(got[0]) and s.last_processing_s is not None


def test_the_waiting_queue_is_bounded_and_a_backlog_is_superseded_by_its_newest_frames() -> None:
    """A worker held up (here by a slow listener) meets a full queue of ready frames: it fuses the
    newest `MAX_BACKLOG_S` of them, in stamp order, not a second of old ones."""
    pipe, _, got = make()
    release = threading.Event()
    busy = threading.Event()

    def slow_viewer(cloud: LiveCloud) -> None:  # runs on the worker thread: keeps it busy
        busy.set()
        release.wait(5.0)

    pipe.clouds.subscribe(slow_viewer)
    pipe.start()
    period_s = 1 / 30
    stamps = [1.0 + k * period_s for k in range(1, 1 + pipeline.MAX_WAITING_FRAMES + 3)]  # a camera at 30 Hz
    try:
        pipe.submit(frame(1.0, tracked=True))
        assert busy.wait(5.0)  # the worker is inside frame 1's publish
        for stamp in stamps:  # queue while the worker is busy
            pipe.submit(frame(stamp, tracked=True))
        assert pipe.stats.superseded == 3  # beyond the queue's bound the oldest waiting frames go
        release.set()
        current = [t for t in stamps[3:] if t >= stamps[-1] - pipeline.MAX_BACKLOG_S]
        assert 3 <= len(current) <= 4
        assert wait_for(lambda: len(got) == 1 + len(current))
        time.sleep(0.05)
    finally:
        pipe.close()
    assert [c.stamp_s for c in got] == [1.0] + current
    s = pipe.stats
    assert (s.fused, s.superseded) == (1 + len(current), len(stamps) - len(current))


def test_close_drops_the_waiting_frame_and_later_submissions() -> None:
    pipe, _, _ = make()
    pipe.submit(frame(1.0, tracked=True))  # never started: it waits
    pipe.close()
    pipe.submit(frame(2.0, tracked=True))
    assert pipe.stats.dropped == {"closed": 2}


def test_concurrent_submitters_and_odometry_keep_the_books_balanced() -> None:
    pipe, poses, got = make(wait_s=0.02)
    pipe.start()
    stop = threading.Event()
    t0 = 1000.0

    def odometry() -> None:
        k = 0
        while not stop.is_set():
            poses.add(Odometry(t0 + 0.01 * k, se2_to_se3(0.01 * k, 0.0, 0.0)))
            k += 1
            time.sleep(0.001)

    def camera(offset: float) -> None:
        for k in range(40):
            pipe.submit(frame(t0 + offset + 0.01 * k))
            time.sleep(0.002)

    threads = [threading.Thread(target=odometry)] + [threading.Thread(target=camera, args=(o,)) for o in (0.0, 0.003, 0.5)]
    try:
        for th in threads:
            th.start()
        for th in threads[1:]:
            th.join()
        stop.set()
        threads[0].join()
        assert wait_for(lambda: pipe.stats.frames_in == pipe.stats.fused + pipe.stats.superseded + sum(pipe.stats.dropped.values()))
    finally:
        pipe.close()
    s = pipe.stats
    assert s.frames_in == 120
    assert s.fused == len(got) > 0
    assert set(s.dropped) <= {"pose_not_yet", "pose_too_old"}
    assert "error" not in s.dropped


@pytest.mark.parametrize("latency_s", [0.15, 0.3])
def test_lagging_odometry_delays_frames_but_keeps_their_rate(latency_s: float) -> None:
    """The simulator on the wall clock, 30 Hz camera, odometry `latency_s` behind it: every frame
    waits for its pose, yet all are fused (the single-slot worker managed 7.4 Hz at 0.15 s)."""
    config = SimLinkConfig(odometry={"latency_s": latency_s},
                           camera={"width": 64, "height": 36, "rate_hz": 30.0})
    with sim_into_fusion(config, MOUNT) as (link, pipe, clouds):
        link.send_velocity(VelocityCommand(0.1, 0.4))
        time.sleep(4.0)
    stamps = [cloud.stamp_s for cloud in clouds]
    fused = [t for t in stamps if t >= stamps[0] + 0.5]  # after start-up
    rate_hz = (len(fused) - 1) / (fused[-1] - fused[0])
    s = pipe.stats
    # Every frame the camera delivered is fused but those still waiting at close (the last
    # `latency_s` of them), so the fused rate is the camera's: ≥ 28 Hz of its 30 Hz.
    assert s.fused >= s.frames_in - math.ceil(latency_s * 30) - 2, s
    assert rate_hz >= 28.0 or s.frames_in < 4.0 * 28, (rate_hz, s)  # (a starved machine slows the camera too)
    assert set(s.dropped) <= {"closed"}, s
