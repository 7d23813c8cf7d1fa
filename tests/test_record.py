"""Session recording (MCAP, Foxglove schemas), crash safety, replay through the pipeline, `rf record`.

One 10 s sim session with driving is recorded through the REST API (module fixture); the tests
read it back with the `mcap` reader, replay it through a second runtime and kill a recording
process with SIGKILL.
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.cli import main as rf_main
from rf.config import parse_config
from rf.fusion import FusionPipeline, PoseBuffer
from rf.links.base import LinkEvent, Odometry, RgbdFrame
from rf.record import channels as ch
from rf.record.config import RecordConfig
from rf.record.reader import Recording
from rf.record.recorder import SessionRecorder
from rf.record.sinks import McapSink
from rf.robot.arbiter import SentCommand
from rf.links.base import VelocityCommand
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer
from support import wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent
CAMERA = {"width": 160, "height": 90, "rate_hz": 30.0}
SESSION_S = 10.0


def sim_config(record_dir: pathlib.Path, **extra) -> dict:
    return {
        "link": {"type": "sim", "maze": "maze.yaml", "camera": CAMERA},
        "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
        "scene": {"enabled": False},
        "teleop": {"max_linear_mps": 0.2, "max_angular_rps": 1.0},
        "record": {"dir": str(record_dir), "cloud_every_n": 5, "frame_queue": 64},
        **extra,
    }


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """Record 10 s of driving (forward, then a left arc) via REST; the file and the stop reply."""
    out = tmp_path_factory.mktemp("rec")
    config = parse_config(sim_config(out), REPO / "configs")
    # (Start-up is not what is measured: at load 28 it took over the default 30 s.)
    server = ThreadedServer(Runtime(config, with_viewer=False), AuthPolicy(None, loopback=True), start_timeout_s=120)
    try:
        http = server.http
        wait_for(lambda: server.runtime.link.connected, what="sim link")
        fused_before = server.runtime.fusion.stats.fused
        # What the session published while it recorded: the baseline the file is held to (how fast
        # the sim and the arbiter run on this machine is bench/bench_record.py's figure).
        published = {"odometry": 0, "rgbd": 0, "sent": 0}  # from before recording/start to after recording/stop
        surely = {"odometry": 0, "rgbd": 0, "sent": 0}  # from start's reply to stop's request: all recorded
        window = {"open": False}

        def counter(name: str):
            def count(_) -> None:
                published[name] += 1
                if window["open"]:
                    surely[name] += 1
            return count

        rt = server.runtime
        unsubscribe = [rt.link.odometry.subscribe(counter("odometry")), rt.link.rgbd.subscribe(counter("rgbd")),
                       rt.arbiter.sent.subscribe(counter("sent"))]
        r = http.post("/api/v1/recording/start", json={"name": "drive"})
        assert r.status_code == 200, r.text
        window["open"] = True
        surely["fused"] = -server.runtime.fusion.stats.fused
        assert http.post("/api/v1/recording/start", json={"name": "again"}).status_code == 409
        lease_id = http.post("/api/v1/lease/acquire", json={"holder": "pytest"}).json()["lease_id"]
        start, inputs = time.monotonic(), 0
        while (elapsed := time.monotonic() - start) < SESSION_S - 0.5:
            angular = 0.0 if elapsed < 4.0 else 0.6
            r = http.post("/api/v1/drive", json={"lease_id": lease_id, "linear_mps": 0.15,
                                                 "angular_rps": angular, "lifetime_s": 0.3})
            if r.status_code == 409:  # a loaded machine let the lease lapse between two inputs: take it again
                lease_id = http.post("/api/v1/lease/acquire", json={"holder": "pytest"}).json()["lease_id"]
                continue
            assert r.status_code == 200, r.text
            inputs += 1
            time.sleep(0.1)
        http.post("/api/v1/estop", json={"reason": "end of test drive"})
        time.sleep(0.5)
        window["open"] = False
        surely["fused"] += server.runtime.fusion.stats.fused
        stop = http.post("/api/v1/recording/stop", json={})
        for off in unsubscribe:
            off()
        assert stop.status_code == 200, stop.text
        assert http.post("/api/v1/recording/stop", json={}).status_code == 409
        fused = server.runtime.fusion.stats.fused - fused_before
    finally:
        server.close()
    path = pathlib.Path(stop.json()["path"])
    return {"path": path, "stop": stop.json(), "fused": fused, "config": config, "inputs": inputs,
            "published": published, "surely": surely}


def test_recording_holds_every_channel_with_foxglove_schemas(session):
    info = Recording(session["path"]).info()
    assert info.complete
    schemas = {c.topic: c.schema for c in info.channels}
    assert schemas == {
        ch.TF: "foxglove.FrameTransforms", ch.ODOM: "foxglove.Odometry", ch.ROBOT_POSE: "foxglove.PoseInFrame",
        ch.DEPTH: "foxglove.CompressedImage", ch.COLOR: "foxglove.CompressedImage",
        ch.CALIBRATION: "foxglove.CameraCalibration", ch.CLOUD: "foxglove.PointCloud",
        ch.SCENE: "foxglove.SceneUpdate", ch.EVENTS: "foxglove.Log",
        ch.COMMAND: "rf.SentCommand", ch.INPUT: "rf.DriveInput", ch.STATS: "rf.RecorderStats",
    }
    # What the writer says it wrote is what the reader finds.
    assert {c.topic: c.count for c in info.channels} == session["stop"]["written"]
    duration = info.duration_s
    assert SESSION_S - 1.0 < duration < SESSION_S + 2.0
    # Against what the session published: no fewer than it published while the recording surely ran
    # (from recording/start's reply to recording/stop's request), no more than it published from
    # before the one to after the other (the round trips took seconds at load 30): small messages
    # are never dropped, frames a writer behind drops are counted.
    published, surely, dropped = session["published"], session["surely"], session["stop"]["dropped"]
    assert set(dropped) <= {ch.DEPTH, ch.COLOR, ch.CLOUD}, dropped
    assert surely["odometry"] > 0 and surely["rgbd"] > 0 and surely["sent"] > 0, surely
    assert surely["odometry"] <= info.count(ch.ODOM) <= published["odometry"]
    assert info.count(ch.ROBOT_POSE) == info.count(ch.ODOM)
    # /tf: odom → base_link per sample, map → odom with the mount once and each second after.
    # (Each second on an idle machine; a loaded one stretches the seconds a little.)
    assert duration / 2 <= info.count(ch.TF) - info.count(ch.ODOM) <= duration + 2
    assert duration / 2 <= info.count(ch.STATS) <= duration + 1
    assert info.count(ch.DEPTH) == info.count(ch.COLOR) == info.count(ch.CALIBRATION) > 0
    assert surely["rgbd"] <= info.count(ch.DEPTH) + dropped.get(ch.DEPTH, 0) <= published["rgbd"]
    assert surely["sent"] <= info.count(ch.COMMAND) <= published["sent"]
    # Every 5th cloud fused, counted in the same two windows.
    assert surely["fused"] // 5 <= info.count(ch.CLOUD) + dropped.get(ch.CLOUD, 0) <= session["fused"] // 5 + 1
    assert info.count(ch.INPUT) == session["inputs"]  # every drive input taken, none dropped
    kinds = [kind for _, kind, _ in info.events]
    assert "lease_acquired" in kinds and "estop" in kinds


def test_recorded_messages_decode_to_the_session(session):
    rec = Recording(session["path"])
    reasons = [m["reason"] for _, _, m in rec.messages([ch.COMMAND])]
    assert "drive" in reasons and reasons[-1] == "estop"
    drives = [m for _, _, m in rec.messages([ch.COMMAND]) if m["reason"] == "drive"]
    assert max(m["linear_mps"] for m in drives) == pytest.approx(0.15)
    assert max(m["angular_rps"] for m in drives) == pytest.approx(0.6)
    inputs = [m for _, _, m in rec.messages([ch.INPUT])]
    assert {m["lease_holder"] for m in inputs} == {"pytest"}
    # The robot drove: forward along +x first, then turned left (yaw grows).
    poses = [m.pose for _, _, m in rec.messages([ch.ROBOT_POSE])]
    x = [p.position.x for p in poses]
    assert x[0] == pytest.approx(-1.5, abs=0.01) and x[-1] > x[0] + 0.5
    yaws = np.unwrap([vtf.SO3(np.array([p.orientation.w, p.orientation.x, p.orientation.y, p.orientation.z]))
                      .compute_yaw_radians() for p in poses])
    assert yaws[0] == pytest.approx(0.0, abs=1e-6) and yaws[-1] > 2.0  # 0.6 rad/s for about 5 s
    # The transform chain is REP-105's, named as the rosbridge link names it: map → odom →
    # base_link → camera_link → camera_optical_frame, with the configured mount.
    tf_messages = [m for _, _, m in rec.messages([ch.TF])]
    fixed = tf_messages[0]
    assert [(t.parent_frame_id, t.child_frame_id) for t in fixed.transforms] == [
        ("map", "odom"), ("base_link", "camera_link"), ("camera_link", "camera_optical_frame")]
    assert fixed.transforms[0].translation.x == pytest.approx(-1.5)
    mount = fixed.transforms[1]
    assert (mount.translation.x, mount.translation.z) == (pytest.approx(0.08), pytest.approx(0.16))
    assert mount.rotation.w == pytest.approx(1.0)  # body axes: the optical turn is the next link
    T_base_optical = ch.transform_of(mount) @ ch.transform_of(fixed.transforms[2])
    np.testing.assert_allclose(T_base_optical.as_matrix(), session["config"].robot.camera_mount.T_base_camera().as_matrix(), atol=1e-9)
    assert {(t.parent_frame_id, t.child_frame_id) for m in tf_messages[1:] for t in m.transforms} >= {("odom", "base_link")}
    # Depth is a 16UC1 PNG in millimetres inside the camera's range; intrinsics match the camera.
    depth = ch.depth_of(next(m for _, _, m in rec.messages([ch.DEPTH])))
    assert depth.shape == (90, 160) and depth.dtype == np.uint16
    valid = depth[depth > 0]
    assert valid.size > 0.3 * depth.size and 100 <= valid.min() and valid.max() <= 2500
    calib = next(m for _, _, m in rec.messages([ch.CALIBRATION]))
    assert (calib.width, calib.height) == (160, 90) and calib.K[2] == pytest.approx(79.5)
    cloud = next(m for _, _, m in rec.messages([ch.CLOUD]))
    assert cloud.frame_id == "map" and ch.cloud_size(cloud) > 1000


def test_driving_is_refused_while_replaying_and_replay_controls(session):
    config = parse_config({"link": {"type": "replay", "file": str(session["path"]), "rate": 1.0},
                           "scene": {"enabled": False}}, REPO / "configs")
    server = ThreadedServer(Runtime(config, with_viewer=False), AuthPolicy(None, loopback=True), start_timeout_s=120)
    try:
        http = server.http
        wait_for(lambda: http.get("/api/v1/replay").json()["position_s"] > 0.5, what="replay playing")
        r = http.post("/api/v1/lease/acquire", json={"holder": "pytest"})
        assert r.status_code == 200, r.text
        r = http.post("/api/v1/drive", json={"lease_id": r.json()["lease_id"], "linear_mps": 0.05, "angular_rps": 0.0})
        assert r.status_code == 503 and "replaying the recording drive.mcap: driving is off" in r.json()["detail"]
        assert http.post("/api/v1/recording/start", json={}).status_code == 200  # a replay can be re-recorded
        http.post("/api/v1/recording/stop", json={})
        paused = http.post("/api/v1/replay/pause", json={"paused": True}).json()
        time.sleep(0.3)
        assert paused["paused"] and http.get("/api/v1/replay").json()["position_s"] == pytest.approx(paused["position_s"], abs=0.05)
        assert http.post("/api/v1/replay/seek", json={"position_s": 1e6}).status_code == 422
        assert http.post("/api/v1/replay/seek", json={"position_s": 2.0}).json()["position_s"] == pytest.approx(2.0)
        assert http.post("/api/v1/replay/rate", json={"rate": 0.0}).status_code == 422
        assert http.post("/api/v1/replay/rate", json={"rate": 4.0}).json()["rate"] == 4.0
        http.post("/api/v1/replay/pause", json={"paused": False})
        wait_for(lambda: http.get("/api/v1/replay").json()["finished"], timeout_s=10, what="replay end")
        assert server.runtime.link.state()["position_s"] == pytest.approx(server.runtime.link.duration_s, abs=0.1)
    finally:
        server.close()


def test_replay_reproduces_the_trajectory_and_the_fused_clouds(session):
    config = parse_config({"link": {"type": "replay", "file": str(session["path"]), "rate": 2.0},
                           "scene": {"enabled": False}, "fusion": session["config"].fusion.model_dump()},
                          REPO / "configs")
    runtime = Runtime(config, with_viewer=False)
    odoms, frames, clouds = [], [], []
    runtime.link.odometry.subscribe(odoms.append)
    runtime.link.rgbd.subscribe(lambda f: frames.append(f.stamp_s))
    runtime.fusion.clouds.subscribe(clouds.append)
    runtime.start()
    try:
        wait_for(lambda: runtime.link.state()["finished"], timeout_s=20, what="replay end")
        time.sleep(0.5)  # the fusion worker's last frame
    finally:
        runtime.close()
    rec = Recording(session["path"])
    recorded = [ch.odometry_of(m) for _, _, m in rec.messages([ch.ODOM])]
    assert len(odoms) == len(recorded)
    replayed_xyz = np.array([o.T_odom_base.translation() for o in odoms])
    recorded_xyz = np.array([o.T_odom_base.translation() for o in recorded])
    np.testing.assert_allclose(replayed_xyz, recorded_xyz, atol=1e-9)
    np.testing.assert_allclose(runtime.T_world_odom.translation(), [-1.5, 0.7, 0.0], atol=1e-9)
    # Replayed stamps run at twice the recorded pace.
    assert (odoms[-1].stamp_s - odoms[0].stamp_s) == pytest.approx((recorded[-1].stamp_s - recorded[0].stamp_s) / 2, rel=1e-6)
    # Which recorded depth frame each replayed cloud came from: replayed stamps are the recorded
    # ones mapped by one affine map (slope 1/rate). At 2× a frame reached late is skipped undecoded.
    depth_stamps = [m.timestamp.ToNanoseconds() for _, _, m in rec.messages([ch.DEPTH])]
    assert 0 < len(frames) and len(frames) + runtime.link.skipped_frames == len(depth_stamps)
    offset_s = odoms[0].stamp_s - recorded[0].stamp_s / 2

    def recorded_ns(replayed_s: float) -> int:
        t_ns = (replayed_s - offset_s) * 2 * 1e9
        return min(depth_stamps, key=lambda d: abs(d - t_ns))

    frame_of_stamp = {round(s, 6): recorded_ns(s) for s in frames}
    replayed = {frame_of_stamp[round(c.stamp_s, 6)]: len(c) for c in clouds}
    assert len(replayed) >= 0.5 * len(frames)  # fusion is latest-wins: a busy machine skips some
    # The replay is the recording: each replayed cloud is what fusing that recorded frame with the
    # replayed odometry gives, at the stamps the replay gave them. (At the recorded stamps, float
    # rounding of the remapped times moves the points of a wall at a round coordinate, which lies
    # on voxel faces, across them: up to ~1 % of a frame.)
    poses = PoseBuffer(history_s=600.0)
    for odom in odoms:
        poses.add(odom)
    offline = FusionPipeline(config.fusion, runtime.T_base_camera, runtime.T_world_odom, poses)
    replayed_stamp = {frame_of_stamp[round(s, 6)]: s for s in frames}
    camera, expected = None, {}
    for topic, _, m in rec.messages([ch.CALIBRATION, ch.DEPTH]):
        if topic == ch.CALIBRATION:
            camera = ch.camera_of(m)
        elif m.timestamp.ToNanoseconds() in replayed:
            t_ns = m.timestamp.ToNanoseconds()
            expected[t_ns] = len(offline.fuse(RgbdFrame(replayed_stamp[t_ns], ch.depth_of(m), 0.001, camera)))
    for t_ns, n in replayed.items():
        assert abs(n - expected[t_ns]) <= 0.005 * expected[t_ns] + 2, (t_ns, n, expected[t_ns])
    # Against the live session's clouds (every 5th was recorded): depth is stored in whole
    # millimetres, and up to half a millimetre along each ray moves points across 1 cm voxel
    # faces, so a replayed frame keeps a few per cent more or fewer voxels than it did live.
    pairs = [(ch.cloud_size(m), replayed[m.timestamp.ToNanoseconds()]) for _, _, m in rec.messages([ch.CLOUD])
             if m.timestamp.ToNanoseconds() in replayed]
    assert len(pairs) >= 0.5 * rec.info().count(ch.CLOUD) * len(frames) / len(depth_stamps)
    live, again = np.array(pairs, dtype=float).T
    assert np.median(np.abs(again - live) / (live + 50)) < 0.03, np.c_[live, again]
    assert np.corrcoef(live, again)[0, 1] > 0.95


class BlockedSink(McapSink):
    """The MCAP sink with a writer that stalls (a full disk, a slow card) until `release` is set."""

    def __init__(self, path: pathlib.Path) -> None:
        super().__init__(path, chunk_size_bytes=1 << 20)
        self.release = threading.Event()

    def _write(self, channel, data, log_ns, publish_ns):
        self.release.wait()
        super()._write(channel, data, log_ns, publish_ns)


def test_a_stalled_writer_drops_only_frames_and_never_blocks_the_callers(tmp_path):
    sink = BlockedSink(tmp_path / "stall.mcap")
    recorder = SessionRecorder(None, RecordConfig(frame_queue=4), vtf.SE3.identity(), vtf.SE3.identity(), sink=sink)
    recorder.start()
    camera = PinholeCamera.from_fov(1.0, 64, 36)
    depth = np.full((36, 64), 1.5, np.float32)
    t0 = time.time()

    def produce() -> None:  # the link, arbiter and fusion threads' calls, while the writer is stuck
        for i in range(120):
            recorder.on_rgbd(RgbdFrame(t0 + i / 30, depth, 1.0, camera))
            recorder.on_sent(SentCommand(VelocityCommand(0.001 * i, 0.0), time.perf_counter(), "drive", None))
            recorder.on_odometry(Odometry(t0 + i / 30, vtf.SE3.identity()))
            recorder.on_event(LinkEvent(t0 + i / 30, "collision", f"bump {i}"))

    producer = threading.Thread(target=produce)
    producer.start()
    producer.join(timeout=30)
    assert not producer.is_alive()  # every call returned although nothing could be written
    dropped = recorder.stats()["dropped"][ch.DEPTH]
    assert dropped >= 120 - 4 - 1  # all but the queue (and a frame the writer may hold)
    sink.release.set()
    stats = recorder.close()
    assert stats["written"][ch.COMMAND] == stats["written"][ch.ODOM] == stats["written"][ch.EVENTS] == 120
    assert stats["written"][ch.DEPTH] + stats["dropped"][ch.DEPTH] == 120
    info = Recording(tmp_path / "stall.mcap").info()
    assert info.count(ch.COMMAND) == 120 and info.count(ch.DEPTH) == stats["written"][ch.DEPTH]
    commands = [m["linear_mps"] for _, _, m in Recording(tmp_path / "stall.mcap").messages([ch.COMMAND])]
    assert commands == pytest.approx([0.001 * i for i in range(120)])  # none lost, in order


@pytest.mark.parametrize("n", [1, 3, 5000])
def test_close_writes_every_command_and_event_queued_before_it(tmp_path, n: int):
    """Messages queued while the writer idles, then close() at once: every one is in the file, in
    order. A burst keeps the writer busy until close(); one or a few (the last zero and the e-stop
    just before a trial's recording stops) are still queued when the writer wakes to find it stopping."""
    recorder = SessionRecorder(tmp_path / "burst.mcap", RecordConfig(), vtf.SE3.identity(), vtf.SE3.identity())
    recorder.start()
    time.sleep(0.3)  # the writer has been round its loop and waits for more
    t0 = time.time()
    for i in range(n):
        recorder.on_sent(SentCommand(VelocityCommand(1e-5 * i, 0.0), time.perf_counter(), "drive", None))
        recorder.on_event(LinkEvent(t0 + i * 1e-4, "collision", f"bump {i}"))
    stats = recorder.close()
    assert stats["written"][ch.COMMAND] == stats["written"][ch.EVENTS] == n
    recording = Recording(tmp_path / "burst.mcap")
    commands = [m["linear_mps"] for _, _, m in recording.messages([ch.COMMAND])]
    assert commands == pytest.approx([1e-5 * i for i in range(n)])
    bumps = [m for _, kind, m in recording.info().events if kind == "collision"]
    assert bumps == [f"bump {i}" for i in range(n)]


KILLED_SCRIPT = """
import pathlib, sys, time
from rf.config import parse_config
from rf.fusion import FusionPipeline, PoseBuffer
from server.runtime import Runtime
config = parse_config({config!r}, pathlib.Path({configs!r}))
runtime = Runtime(config, with_viewer=False)
runtime.start()
print("recording", flush=True)
time.sleep(60)
"""


def test_a_recording_killed_with_sigkill_stays_readable_and_loses_at_most_1_5_s(tmp_path):
    """kill -9 while recording (default flush interval): the official `mcap` reader reads the file
    up to its last flushed chunk, which ends at most 1.5 s before the kill (log times are the
    server's receipt times, so they compare with the kill's wall time)."""
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader

    config = sim_config(tmp_path)
    config["record"] = {"dir": str(tmp_path), "on_start": True}
    script = KILLED_SCRIPT.format(config=config, configs=str(REPO / "configs"))
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, cwd=REPO,
                            env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert proc.stdout.readline().strip() == "recording"
        time.sleep(4.0)
        path = next(tmp_path.glob("*.mcap"))
    finally:
        killed_s = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    log_times_s = []
    with open(path, "rb") as f:
        try:
            for _, _, message in NonSeekingReader(f).iter_messages(log_time_order=False):
                log_times_s.append(message.log_time * 1e-9)
        except McapError:  # the chunk being written when the process died
            pass
    assert len(log_times_s) > 100
    lost_s = killed_s - max(log_times_s)
    assert lost_s <= 1.5, f"the last {lost_s:.2f} s before the kill are lost"
    rec = Recording(path)
    assert not rec.complete  # no summary: the process never closed it
    info = rec.info()
    assert info.count(ch.DEPTH) > 0 and info.count(ch.TF) > info.count(ch.ODOM) > 50 * 2.0
    odom = [ch.odometry_of(m) for _, _, m in rec.messages([ch.ODOM])]
    assert all(b.stamp_s > a.stamp_s for a, b in zip(odom, odom[1:]))


def test_rf_record_info_and_export(session, tmp_path, capsys):
    assert rf_main(["record", "info", str(session["path"])]) == 0
    out = capsys.readouterr().out
    assert "complete: yes" in out and "/camera/depth" in out and "foxglove.PointCloud" in out and "estop" in out
    assert rf_main(["record", "export", str(session["path"]), "--csv", "--out", str(tmp_path)]) == 0
    events = (tmp_path / "drive_events.csv").read_text().splitlines()
    trajectory = np.loadtxt(tmp_path / "drive_trajectory.csv", delimiter=",", skiprows=1)
    assert events[0] == "stamp_s,kind,message" and any(",estop," in line for line in events)
    assert trajectory.shape[1] == 9 and trajectory[0, 1] == pytest.approx(-1.5, abs=0.01)
    assert len(trajectory) == Recording(session["path"]).info().count(ch.ODOM)  # the first sample too
    assert trajectory[-1, 1] > trajectory[0, 1] + 0.5
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap")
    assert rf_main(["record", "info", str(bad)]) == 2
    assert "is not an MCAP file" in capsys.readouterr().err


def test_foxglove_live_serves_the_same_channels(tmp_path):
    """A Foxglove WebSocket client on foxglove-sdk's own loopback port (subprotocol foxglove.sdk.v1)
    sees the channels advertised and gets odometry. Browsers and the protocol's other name
    (foxglove.websocket.v1: older Foxglove apps, Lichtblick) come through the app's
    /api/v1/foxglove: tests/test_foxglove_proxy.py."""
    subprotocol = "foxglove.sdk.v1"
    import asyncio
    import json as jsonlib

    import websockets
    from google.protobuf.descriptor_pb2 import FileDescriptorSet

    from server.threaded import free_port

    port = free_port()
    config = sim_config(tmp_path)
    config["record"] = {"foxglove_port": port}
    runtime = Runtime(parse_config(config, REPO / "configs"), with_viewer=False)
    runtime.start()

    async def client() -> tuple[dict, bytes]:
        async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[subprotocol]) as ws:
            assert ws.subprotocol == subprotocol
            channels: dict[str, dict] = {}
            deadline = time.monotonic() + 20
            while not {ch.ODOM, ch.TF, ch.DEPTH, ch.CLOUD, ch.COMMAND} <= set(channels):
                assert time.monotonic() < deadline, f"advertised only {sorted(channels)}"
                msg = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(msg, str) and jsonlib.loads(msg)["op"] == "advertise":
                    channels.update({c["topic"]: c for c in jsonlib.loads(msg)["channels"]})
            await ws.send(jsonlib.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channels[ch.ODOM]["id"]}]}))
            while True:
                msg = await asyncio.wait_for(ws.recv(), 10)
                if isinstance(msg, bytes) and msg[0] == 1:  # MessageData: opcode, subscription id, log time, payload
                    return channels, msg[1 + 4 + 8:]

    try:
        channels, payload = asyncio.run(client())
    finally:
        runtime.close()
    odom = channels[ch.ODOM]
    assert (odom["encoding"], odom["schemaName"], odom["schemaEncoding"]) == ("protobuf", "foxglove.Odometry", "protobuf")
    assert channels[ch.COMMAND]["encoding"] == "json"
    import base64

    descriptors = FileDescriptorSet.FromString(base64.b64decode(odom["schema"]))
    assert any(f.name.endswith("Odometry.proto") for f in descriptors.file)
    from foxglove_schemas_protobuf.Odometry_pb2 import Odometry as FoxgloveOdometry

    pose = ch.odometry_of(FoxgloveOdometry.FromString(payload))
    np.testing.assert_allclose(pose.T_odom_base.translation(), [0.0, 0.0, 0.0], atol=1e-6)  # at rest at the start


def test_in_a_recorded_drive_no_odometry_motion_precedes_its_command(session):
    """One clock per field: log times are receipt times on the server and header stamps capture
    times in the link's clock, so in both orders the first command comes before the first motion."""
    from mcap.reader import make_reader

    with open(session["path"], "rb") as f:
        reader = make_reader(f)
        first_drive = first_motion = None
        for _, channel, message in reader.iter_messages(topics=[ch.COMMAND, ch.ODOM], log_time_order=True):
            if channel.topic == ch.COMMAND and first_drive is None:
                command = json.loads(message.data)
                if abs(command["linear_mps"]) > 1e-6:
                    first_drive = (message.log_time, message.publish_time, command["stamp_s"])
            elif channel.topic == ch.ODOM and first_motion is None:
                from foxglove_schemas_protobuf.Odometry_pb2 import Odometry as FoxgloveOdometry

                odom = FoxgloveOdometry.FromString(message.data)
                if abs(odom.linear_velocity.x) > 1e-4:
                    first_motion = (message.log_time, message.publish_time, odom.timestamp.ToNanoseconds())
    assert first_drive is not None and first_motion is not None
    assert first_motion[0] > first_drive[0]  # log time: received after the command was sent
    assert first_motion[1] > first_drive[1] and first_motion[2] > ch.stamp_ns(first_drive[2])  # capture stamps too


def test_exports_give_the_corrected_and_the_odometry_trajectory(tmp_path):
    """A correction that moves during the recording: the corrected columns follow it, the odometry
    columns stay on the first map → odom, and the first sample is a row."""
    from rf.record.export import export_csv

    corrections = [vtf.SE3.from_translation(np.array([-1.5, 0.7, 0.0]))]
    recorder = SessionRecorder(tmp_path / "moved.mcap", RecordConfig(), lambda: corrections[-1], vtf.SE3.identity())
    recorder.start(thread=False)
    for i in range(20):
        if i == 10:  # the localiser shifts map → odom by 5 cm in y
            corrections.append(vtf.SE3.from_translation(np.array([-1.5, 0.75, 0.0])))
        recorder.on_odometry(Odometry(100.0 + i * 0.1, vtf.SE3.from_translation(np.array([0.01 * i, 0.0, 0.0]))))
        recorder.write_pending()
    recorder.close()
    _, trajectory_path = export_csv(Recording(tmp_path / "moved.mcap"), tmp_path)
    rows = np.loadtxt(trajectory_path, delimiter=",", skiprows=1)
    assert len(rows) == 20 and rows[0, 0] == pytest.approx(100.0)
    np.testing.assert_allclose(rows[:, 1], -1.5 + 0.01 * np.arange(20), atol=1e-5)
    np.testing.assert_allclose(rows[:, 2], [0.7] * 10 + [0.75] * 10, atol=1e-5)  # corrected
    np.testing.assert_allclose(rows[:, 5], [0.7] * 20, atol=1e-5)  # odometry alone
    tf = [m for _, _, m in Recording(tmp_path / "moved.mcap").messages([ch.TF]) if ch.world_odom_of(m) is not None]
    assert [round(ch.world_odom_of(m).translation()[1], 3) for m in tf][:2] == [0.7, 0.75]  # /tf updates


def test_a_link_coming_up_is_logged_at_info_and_going_down_as_a_warning():
    from foxglove_schemas_protobuf.Log_pb2 import Log

    up = ch.event_log(LinkEvent(0.0, "link", "link connected", {"state": "connected"}))
    down = ch.event_log(LinkEvent(0.0, "link", "link reconnecting", {"state": "reconnecting"}))
    assert (up.level, down.level) == (Log.Level.INFO, Log.Level.WARNING)
