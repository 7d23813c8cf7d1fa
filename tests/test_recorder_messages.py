"""What each of the recorder's listeners writes, read back from the file: content, stamps and
which frames are kept (in process, the writer run on the test's thread; quick enough for
`make mutate`'s record group — tests/test_record.py's session round trip takes a minute)."""

from __future__ import annotations

import json
import queue
import threading
import time

import numpy as np
import pytest
import viser.transforms as vtf
from mcap.reader import make_reader

from rf.camera import PinholeCamera
from rf.fusion.live_cloud import LiveCloud
from rf.links.base import LinkEvent, LinkState, LinkStatus, Odometry, RgbdFrame, VelocityCommand
from rf.record import channels as ch
from rf.record.config import RecordConfig
from rf.record.reader import Recording
from rf.record.recorder import SessionRecorder
from rf.record.sinks import McapSink
from rf.robot.arbiter import DriveInput, SentCommand
from support import wait_for

RECEIVED_S, LINK_S = 1000.0, 50.0  # the recorder's two clocks, held still


def cloud(stamp_s: float, n: int) -> LiveCloud:
    return LiveCloud(np.zeros((n, 3), np.float32), np.zeros((n, 3), np.uint8), np.zeros(n, np.uint8), stamp_s, 0.01, {},
                     vtf.SE3.identity())


@pytest.fixture
def recording(tmp_path):
    recorder = SessionRecorder(tmp_path / "listeners.mcap", RecordConfig(image_every_n=3, cloud_every_n=3),
                               vtf.SE3.identity(), vtf.SE3.identity(), goal_radius_m=0.2,
                               clock=lambda: RECEIVED_S, link_clock=lambda: LINK_S, monotonic=lambda: 0.0)
    recorder.start(thread=False)
    drive = DriveInput(0.1, -0.2, True, 0.0, seq=7)
    recorder.on_event(LinkEvent(1.0, "lease_acquired", "P01 holds the lease", {"holder": "P01"}))
    recorder.on_input(drive)
    recorder.on_sent(SentCommand(VelocityCommand(0.1, -0.2), 0.0, "drive", drive))
    recorder.on_event(LinkEvent(2.0, "lease_released", "P01 let go"))
    recorder.on_input(DriveInput(0.0, 0.0, False, 0.0, seq=8))
    recorder.on_sent(SentCommand(VelocityCommand(0.0, 0.0), 0.0, "no-lease", None))
    recorder.on_link_event(LinkEvent(42.5, "collision", "bump"))  # in the link's own clock
    recorder.on_event(LinkEvent(3.0, "goal_reached", "g1 reached", {"stamp_link_s": 48.25}))  # the tracker's stamp
    recorder.on_event(LinkEvent(4.0, "note", "odd stamp", {"stamp_link_s": "soon"}))  # not a float: stamped on receipt
    recorder.on_link_status(LinkStatus(LinkState.DISCONNECTED, "cable out"))
    recorder.on_link_status(LinkStatus(LinkState.CONNECTED))
    recorder.on_goals([("g1", 1.0, 2.0, True), ("g2", -1.0, 0.5, False)])
    camera = PinholeCamera.from_fov(1.0, 8, 6)
    for i in range(4):  # image_every_n = 3: the first and the fourth
        recorder.on_rgbd(RgbdFrame(10.0 + i, np.full((6, 8), 1.5, np.float32), 1.0, camera))
        recorder.on_cloud(cloud(20.0 + i, 5 + i))  # cloud_every_n = 3: likewise
    assert recorder.write_pending()
    stats = recorder.close()
    return Recording(tmp_path / "listeners.mcap"), stats


def test_commands_and_inputs_carry_their_twist_seq_and_the_lease_holder_then(recording) -> None:
    rec, _ = recording
    assert [m for _, _, m in rec.messages([ch.COMMAND])] == [
        {"stamp_s": LINK_S, "linear_mps": 0.1, "angular_rps": -0.2, "reason": "drive", "seq": 7},
        {"stamp_s": LINK_S, "linear_mps": 0.0, "angular_rps": 0.0, "reason": "no-lease", "seq": None}]
    assert [m for _, _, m in rec.messages([ch.INPUT])] == [
        {"stamp_s": LINK_S, "linear_mps": 0.1, "angular_rps": -0.2, "deadman": True, "seq": 7, "lease_holder": "P01"},
        {"stamp_s": LINK_S, "linear_mps": 0.0, "angular_rps": 0.0, "deadman": False, "seq": 8, "lease_holder": None}]


def test_events_are_stamped_in_the_links_clock_or_their_own_and_link_states_are_events(recording) -> None:
    rec, _ = recording
    # (An event's data follows its message as JSON.)
    assert rec.info().events == sorted([
        (LINK_S, "lease_acquired", 'P01 holds the lease {"holder": "P01"}'), (LINK_S, "lease_released", "P01 let go"),
        (42.5, "collision", "bump"), (48.25, "goal_reached", 'g1 reached {"stamp_link_s": 48.25}'),
        (LINK_S, "note", 'odd stamp {"stamp_link_s": "soon"}'),
        (LINK_S, "link", 'link disconnected: cable out {"state": "disconnected"}'),
        (LINK_S, "link", 'link connected {"state": "connected"}')])


def test_goals_are_drawn_where_they_are_with_the_goal_radius(recording) -> None:
    rec, _ = recording
    scene = [m for _, _, m in rec.messages([ch.SCENE])][-1]
    goals = {e.id: e.cylinders[0] for e in scene.entities if e.id.startswith("goal/")}
    assert set(goals) == {"goal/g1", "goal/g2"}
    assert (goals["goal/g1"].pose.position.x, goals["goal/g1"].pose.position.y) == (1.0, 2.0)
    assert goals["goal/g2"].size.x == pytest.approx(0.4)  # 2 × goal_radius_m
    assert goals["goal/g1"].color.g > goals["goal/g1"].color.r  # reached: green
    assert goals["goal/g2"].color.r > goals["goal/g2"].color.g


def test_every_nth_frame_and_cloud_is_written_whole_and_counted(recording) -> None:
    rec, stats = recording
    info = rec.info()
    assert info.count(ch.DEPTH) == info.count(ch.CALIBRATION) == 2 and info.count(ch.COLOR) == 0  # no colour given
    assert [m.timestamp.ToNanoseconds() * 1e-9 for _, _, m in rec.messages([ch.DEPTH])] == [10.0, 13.0]
    assert [ch.cloud_size(m) for _, _, m in rec.messages([ch.CLOUD])] == [5, 8]
    assert [m.timestamp.ToNanoseconds() * 1e-9 for _, _, m in rec.messages([ch.CLOUD])] == [20.0, 23.0]
    assert stats["written"][ch.DEPTH] == 2 and stats["written"][ch.CLOUD] == 2 and stats["dropped"] == {}
    assert stats["written"][ch.COMMAND] == 2 and stats["written"][ch.EVENTS] == 7 and stats["error"] is None


class FullDisk(McapSink):
    def _write(self, channel, data, log_ns, publish_ns):
        raise OSError(28, "No space left on device")


def test_a_failed_write_is_logged_once_as_an_error_with_its_traceback(tmp_path, caplog) -> None:
    path = tmp_path / "full.mcap"
    recorder = SessionRecorder(None, RecordConfig(), vtf.SE3.identity(), vtf.SE3.identity(),
                               sink=FullDisk(path, chunk_size_bytes=1 << 20))
    recorder.start(thread=False)
    recorder.on_sent(SentCommand(VelocityCommand(0.1, 0.0), 0.0, "drive", None))
    assert recorder.write_pending() is False
    errors = [r for r in caplog.records if r.name == "rf.record.recorder" and r.levelname == "ERROR"]
    assert [r.getMessage() for r in errors] == [
        "recording (live) failed, no more messages are written: [Errno 28] No space left on device"]
    assert errors[0].exc_info is not None and errors[0].exc_info[0] is OSError
    assert recorder.stats()["error"] == errors[0].getMessage()
    assert recorder.stats()["path"] is None  # a sink without a file (null, not 'None')


def test_each_flush_interval_a_chunk_and_each_second_the_stats_scene_and_map_to_odom(tmp_path) -> None:
    """Four seconds of odometry at 8 Hz on a fake clock (steps of 1/8 s, exact in binary): a flush
    every 0.5 s, and at 1, 2, 3 and 4 s a stats message (what was written, the new flushes), the
    scene (so a seek finds the goals) and map → odom again; the file's summary says the same."""
    path = tmp_path / "periodic.mcap"
    now_s = [0.0]
    T_world_odom = vtf.SE3.from_translation(np.array([1.0, 2.0, 0.0]))
    recorder = SessionRecorder(path, RecordConfig(flush_interval_s=0.5), T_world_odom, vtf.SE3.identity(),
                               clock=lambda: now_s[0], link_clock=lambda: now_s[0], monotonic=lambda: now_s[0])
    recorder.start(thread=False)
    recorder.on_goals([("g1", 1.0, 2.0, False)])
    for k in range(33):  # 0 .. 4 s
        now_s[0] = k / 8
        recorder.on_odometry(Odometry(now_s[0], vtf.SE3.identity()))
        assert recorder.write_pending()
    recorder.close()
    assert recorder.flush_intervals_s == [0.5] * 8
    # Receipt of each chunk's oldest message → its flush. The sample of a flush's instant is written
    # before that flush, the periodic messages of a whole second after it: a chunk that starts on a
    # whole second (the goals at 0 s, then the stats) is at risk 0.5 s, one that starts 1/8 s past a
    # half second 0.375 s.
    assert recorder.at_risk_s == [0.5, 0.375] * 4
    assert len(recorder.chunk_bytes) == 8 and min(recorder.chunk_bytes) > 0
    rec = Recording(path)
    stats = [m for _, _, m in rec.messages([ch.STATS])]
    assert [m["stamp_s"] for m in stats] == [1.0, 2.0, 3.0, 4.0]
    # Each counts what was written up to it, the sample of that instant included (written first).
    assert [m["written"][ch.ODOM] for m in stats] == [9, 17, 25, 33]
    assert [m["flushes"] for m in stats] == [2, 4, 6, 8]
    assert [m["at_risk_s"] for m in stats] == [[0.5, 0.375]] * 4
    assert all(m["flush_intervals_s"] == [0.5, 0.5] and m["max_at_risk_s"] == 0.5 for m in stats)
    assert all(m["max_flush_interval_s"] == 0.5 and m["last_flush_interval_s"] == 0.5 for m in stats)
    assert [m["last_chunk_bytes"] for m in stats] == [recorder.chunk_bytes[i] for i in (1, 3, 5, 7)]
    assert [m["max_chunk_bytes"] for m in stats] == [max(recorder.chunk_bytes[:i]) for i in (2, 4, 6, 8)]
    assert all(m["queued_messages"] == 0 and m["queued_frames"] == 0 and m["dropped"] == {} for m in stats)
    assert all(m["max_frame_at_risk_s"] is None for m in stats)  # no frame recorded
    assert sum(recorder.chunk_bytes) <= path.stat().st_size  # what each flush wrote, not where the file ends
    world_odom = [(m.transforms[0].timestamp.ToNanoseconds() * 1e-9, m.transforms[0].translation.y)
                  for _, _, m in rec.messages([ch.TF]) if ch.world_odom_of(m) is not None]
    assert world_odom == [(0.0, 2.0), (1.0, 2.0), (2.0, 2.0), (3.0, 2.0), (4.0, 2.0)]  # first sample, then each second
    scenes = [m for _, _, m in rec.messages([ch.SCENE])]
    assert len(scenes) == 5 and all({e.id for e in s.entities} == {"twin", "goal/g1"} for s in scenes)
    with open(path, "rb") as f:  # a topic is registered once, however many messages it has
        topics = [c.topic for c in make_reader(f).get_summary().channels.values()]
    assert len(topics) == len(set(topics)) and ch.ODOM in topics
    summary = rec.metadata()
    assert int(summary[f"written {ch.ODOM}"]) == 33 and int(summary["flushes"]) == 8
    assert float(summary["max_flush_interval_s"]) == 0.5 and float(summary["flush_interval_s"]) == 0.5
    assert float(summary["max_at_risk_s"]) == 0.5 and int(summary["max_chunk_bytes"]) == max(recorder.chunk_bytes)


@pytest.mark.parametrize("color_order", ["rgb", "bgr"])
def test_a_colour_frame_is_written_whole_and_frames_count_their_own_risk(tmp_path, color_order: str) -> None:
    """A frame with colour: calibration, colour (a JPEG of that colour, in RGB whichever order the
    camera gives) and depth, stamped with the capture; a flush 0.5 s after its receipt counts the
    frame's own at-risk time (apart from the messages'), and the file's summary has it."""
    path = tmp_path / "colour.mcap"
    now_s = [10.0]
    recorder = SessionRecorder(path, RecordConfig(flush_interval_s=0.5), vtf.SE3.identity(), vtf.SE3.identity(),
                               clock=lambda: now_s[0], link_clock=lambda: now_s[0], monotonic=lambda: now_s[0])
    recorder.start(thread=False)
    rgb = np.zeros((6, 8, 3), np.uint8)
    rgb[...] = (200, 40, 10)
    colour = rgb if color_order == "rgb" else rgb[..., ::-1].copy()
    recorder.on_rgbd(RgbdFrame(9.75, np.full((6, 8), 1.5, np.float32), 1.0, PinholeCamera.from_fov(1.0, 8, 6),
                               color=colour, color_order=color_order))
    assert recorder.write_pending()
    now_s[0] = 10.25
    recorder.on_sent(SentCommand(VelocityCommand(0.0, 0.0), 0.0, "stale", None))  # a message, received later
    now_s[0] = 10.5
    assert recorder.write_pending()  # the flush falls due
    recorder.close()
    assert recorder.frame_at_risk_s == [0.5] and recorder.at_risk_s == [0.25]
    rec = Recording(path)
    shown = [ch.color_of(m) for _, _, m in rec.messages([ch.COLOR])]
    assert len(shown) == 1 and np.abs(shown[0].astype(int) - (200, 40, 10)).max() <= 12  # JPEG
    assert [m.timestamp.ToNanoseconds() * 1e-9 for _, _, m in rec.messages([ch.COLOR])] == [9.75]
    assert rec.info().count(ch.CALIBRATION) == rec.info().count(ch.DEPTH) == 1
    assert float(rec.metadata()["max_frame_at_risk_s"]) == 0.5


def test_a_threaded_recording_reports_itself_and_its_file_says_what_wrote_it(tmp_path) -> None:
    """stats() before, during and after (path, recording, start, a duration that stops with it,
    bytes); the two named daemon writer threads, gone after close(); the file (in folders made for
    it): reality-fusion's profile, zstd chunks of the configured size, the session's and the
    recorder's metadata records."""
    path = tmp_path / "made" / "for" / "it.mcap"
    now_s = [100.0]
    recorder = SessionRecorder(path, RecordConfig(chunk_size_bytes=4096), vtf.SE3.identity(), vtf.SE3.identity(),
                               metadata={"who": "pytest"}, clock=lambda: now_s[0])
    before = recorder.stats()
    assert (before["path"], before["recording"], before["started_s"], before["duration_s"]) == (str(path), False, None, 0.0)
    recorder.start()
    threads = {t.name: t.daemon for t in threading.enumerate() if t.name.startswith("session-recorder")}
    assert threads == {"session-recorder": True, "session-recorder-frames": True}
    now_s[0] = 102.5
    during = recorder.stats()
    assert (during["recording"], during["started_s"], during["duration_s"]) == (True, 100.0, 2.5)
    for i in range(200):  # more than one 4 KiB chunk
        recorder.on_sent(SentCommand(VelocityCommand(1e-3 * i, 0.0), 0.0, "drive", None))
    time.sleep(0.3)  # both writers idle a while (and keep waiting for more) ...
    recorder.on_rgbd(RgbdFrame(101.0, np.full((6, 8), 1.5, np.float32), 1.0, PinholeCamera.from_fov(1.0, 8, 6)))
    recorder.on_cloud(cloud(101.0, 4))  # ... then a frame and a cloud still get written
    now_s[0] = 103.0
    after = recorder.close()
    assert (after["recording"], after["duration_s"], after["written"][ch.COMMAND]) == (False, 3.0, 200)
    assert after["written"][ch.DEPTH] == after["written"][ch.CLOUD] == 1
    assert after["bytes"][ch.COMMAND] > 200 * 20 and after["error"] is None
    assert not [t for t in threading.enumerate() if t.name.startswith("session-recorder")]
    now_s[0] = 200.0
    assert recorder.stats()["duration_s"] == 3.0  # stopped: its duration stays
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert (header.profile, header.library) == ("reality-fusion", "reality-fusion rf.record")
    assert len(summary.chunk_indexes) > 1 and {c.compression for c in summary.chunk_indexes} == {"zstd"}
    # One channel a topic (registered once), a JSON channel with its own schema.
    topics = [c.topic for c in summary.channels.values()]
    assert len(topics) == len(set(topics))
    command = next(c for c in summary.channels.values() if c.topic == ch.COMMAND)
    name, schema = ch.JSON_SCHEMAS[ch.COMMAND]
    assert (summary.schemas[command.schema_id].name, json.loads(summary.schemas[command.schema_id].data)) == (name, schema)
    assert metadata["session"] == {"who": "pytest"} and metadata["recorder"][f"written {ch.COMMAND}"] == "200"


def fake_clock_recorder(path, now_s: list[float], T_world_odom=vtf.SE3.identity(), **config) -> SessionRecorder:
    """A recorder whose three clocks read `now_s[0]`, run by the test's thread (`write_pending`)."""
    recorder = SessionRecorder(path, RecordConfig(**config), T_world_odom, vtf.SE3.identity(),
                               clock=lambda: now_s[0], link_clock=lambda: now_s[0], monotonic=lambda: now_s[0])
    recorder.start(thread=False)
    return recorder


def test_before_any_lease_or_goal_an_input_has_no_holder_and_the_scene_no_goals_then_goals_of_0_1_m(tmp_path) -> None:
    """A stats second before anything was given: an input without a lease holder (null, not ''),
    the scene with the twin alone; then goals drawn with the default goal radius, 0.1 m."""
    path = tmp_path / "defaults.mcap"
    now_s = [0.0]
    recorder = fake_clock_recorder(path, now_s)
    recorder.on_input(DriveInput(0.0, 0.0, False, 0.0, seq=1))
    assert recorder.write_pending()
    now_s[0] = 1.0  # the stats second: the scene re-sent before any goals came
    assert recorder.write_pending()
    recorder.on_goals([("g1", 1.0, 2.0, False)])
    assert recorder.write_pending()
    assert recorder.close()["error"] is None
    rec = Recording(path)
    assert [m["lease_holder"] for _, _, m in rec.messages([ch.INPUT])] == [None]
    scenes = [m for _, _, m in rec.messages([ch.SCENE])]
    assert [{e.id for e in s.entities} for s in scenes] == [{"twin"}, {"twin", "goal/g1"}]
    goal = next(e for e in scenes[-1].entities if e.id == "goal/g1").cylinders[0]
    assert goal.size.x == pytest.approx(0.2)  # 2 × the default goal_radius_m


def test_a_sample_written_late_gets_the_map_to_odom_captured_with_it(tmp_path) -> None:
    """The localiser moves map → odom after a sample was queued and before the writer gets to it:
    /tf holds the correction that sample was shown with, then the new one with the next sample."""
    path = tmp_path / "late.mcap"
    now_s = [0.0]
    corrections = [vtf.SE3.from_translation(np.array([1.0, 0.0, 0.0]))]
    recorder = fake_clock_recorder(path, now_s, T_world_odom=lambda: corrections[-1])
    recorder.on_odometry(Odometry(0.0, vtf.SE3.identity()))
    corrections.append(vtf.SE3.from_translation(np.array([2.0, 0.0, 0.0])))  # before the write
    assert recorder.write_pending()
    recorder.on_odometry(Odometry(0.1, vtf.SE3.identity()))
    assert recorder.write_pending()
    recorder.close()
    rec = Recording(path)
    world_odom_x_m = [ch.world_odom_of(m).translation()[0] for _, _, m in rec.messages([ch.TF])
                      if ch.world_odom_of(m) is not None]
    assert world_odom_x_m == pytest.approx([1.0, 2.0])
    assert [m.pose.position.x for _, _, m in rec.messages([ch.ROBOT_POSE])] == pytest.approx([1.0, 2.0])


def test_the_stats_last_flush_interval_and_chunk_are_the_latest_and_none_before_the_first(tmp_path) -> None:
    """With flushes every 1.5 s the first stats second comes before any flush (no last interval,
    no last chunk); with flushes at 0.5, 1.0 and 1.75 s the stats at 2 s give 0.75 s, the last."""
    now_s = [0.0]
    slow = fake_clock_recorder(tmp_path / "slow.mcap", now_s, flush_interval_s=1.5)
    for now_s[0] in (0.0, 1.0, 1.5, 2.0):
        slow.on_odometry(Odometry(now_s[0], vtf.SE3.identity()))
        assert slow.write_pending()
    slow.close()
    stats = [m for _, _, m in Recording(tmp_path / "slow.mcap").messages([ch.STATS])]
    assert [(m["flushes"], m["last_flush_interval_s"], m["last_chunk_bytes"]) for m in stats] == [
        (0, None, None), (1, 1.5, slow.chunk_bytes[0])]

    now_s[0] = 0.0
    uneven = fake_clock_recorder(tmp_path / "uneven.mcap", now_s, flush_interval_s=0.5)
    for now_s[0] in (0.0, 0.5, 1.0, 1.75, 2.0):
        uneven.on_odometry(Odometry(now_s[0], vtf.SE3.identity()))
        assert uneven.write_pending()
    uneven.close()
    assert uneven.flush_intervals_s == [0.5, 0.5, 0.75]
    stats = [m for _, _, m in Recording(tmp_path / "uneven.mcap").messages([ch.STATS])]
    assert [(m["stamp_s"], m["last_flush_interval_s"], m["last_chunk_bytes"]) for m in stats] == [
        (1.0, 0.5, uneven.chunk_bytes[1]), (2.0, 0.75, uneven.chunk_bytes[2])]


def test_one_write_pending_writes_every_queued_frame(tmp_path) -> None:
    now_s = [0.0]
    recorder = fake_clock_recorder(tmp_path / "frames.mcap", now_s)
    camera = PinholeCamera.from_fov(1.0, 8, 6)
    for i in range(3):
        recorder.on_rgbd(RgbdFrame(10.0 + i, np.full((6, 8), 1.5, np.float32), 1.0, camera))
    assert recorder.write_pending()  # once: the queues are empty after it
    assert recorder.stats()["written"] == {ch.CALIBRATION: 3, ch.DEPTH: 3}
    recorder.close()


def test_a_cloud_counts_as_a_frame_at_risk_not_as_a_message(tmp_path) -> None:
    now_s = [10.0]
    recorder = fake_clock_recorder(tmp_path / "cloud.mcap", now_s, cloud_every_n=1)
    recorder.on_cloud(cloud(9.5, 4))
    assert recorder.write_pending()
    now_s[0] = 10.5
    assert recorder.write_pending()  # the flush falls due
    recorder.close()
    assert recorder.frame_at_risk_s == [0.5] and recorder.at_risk_s == []


def test_a_uint16_depth_frame_is_written_in_millimetres_through_its_depth_scale(tmp_path) -> None:
    now_s = [0.0]
    recorder = fake_clock_recorder(tmp_path / "depth.mcap", now_s)
    raw = np.full((6, 8), 3000, np.uint16)  # 0.5 mm units: 1.5 m
    recorder.on_rgbd(RgbdFrame(1.0, raw, 0.0005, PinholeCamera.from_fov(1.0, 8, 6)))
    assert recorder.write_pending()
    recorder.close()
    (depth_mm,) = [ch.depth_of(m) for _, _, m in Recording(tmp_path / "depth.mcap").messages([ch.DEPTH])]
    assert (depth_mm == 1500).all()


class RacedFrameQueue(queue.Queue):
    """A frame queue that looked full to the recorder's first put, but the writer took that frame
    before the recorder could drop it (its get finds the queue empty)."""

    def __init__(self, maxsize: int) -> None:
        super().__init__(maxsize)
        self.raced = False

    def put_nowait(self, item) -> None:
        if not self.raced:
            self.raced = True
            raise queue.Full
        super().put_nowait(item)


def test_a_frame_put_while_the_writer_empties_the_full_queue_is_still_queued(tmp_path) -> None:
    now_s = [0.0]
    recorder = fake_clock_recorder(tmp_path / "raced.mcap", now_s)
    recorder._frames = RacedFrameQueue(recorder.config.frame_queue)
    recorder.on_rgbd(RgbdFrame(1.0, np.full((6, 8), 1.5, np.float32), 1.0, PinholeCamera.from_fov(1.0, 8, 6)))
    assert recorder._frames.raced
    assert recorder.write_pending()
    stats = recorder.close()
    assert stats["written"][ch.DEPTH] == 1 and stats["dropped"] == {}  # neither lost nor counted dropped


class ClosingFails(McapSink):
    def close(self) -> None:
        super().close()
        raise OSError(28, "No space left on device")


def test_a_failed_close_is_reported_with_the_path_and_logged_with_its_traceback(tmp_path, caplog) -> None:
    path = tmp_path / "closing.mcap"
    failures = []
    recorder = SessionRecorder(path, RecordConfig(), vtf.SE3.identity(), vtf.SE3.identity(),
                               sink=ClosingFails(path, chunk_size_bytes=1 << 20), on_failure=failures.append)
    recorder.start(thread=False)
    stats = recorder.close()
    expected = f"closing recording {path} failed: [Errno 28] No space left on device"
    assert stats["error"] == expected and failures == [expected] and not stats["recording"]
    errors = [r for r in caplog.records if r.name == "rf.record.recorder" and r.levelname == "ERROR"]
    assert [r.getMessage() for r in errors] == [expected]
    assert errors[0].exc_info is not None and errors[0].exc_info[0] is OSError


class WatchedQueue(queue.Queue):
    """The recorder's queue, keeping how long each blocking get() was allowed to wait."""

    def __init__(self, maxsize: int = 0) -> None:
        super().__init__(maxsize)
        self.waits_s: list[float | None] = []

    def get(self, block: bool = True, timeout: float | None = None):
        if block:
            self.waits_s.append(timeout)
        return super().get(block, timeout)


def watched(recorder: SessionRecorder) -> tuple[WatchedQueue, WatchedQueue]:
    recorder._messages, recorder._frames = WatchedQueue(), WatchedQueue(recorder.config.frame_queue)
    return recorder._messages, recorder._frames


def test_idle_writer_threads_wait_at_most_0_1_s_and_never_past_the_next_flush(tmp_path) -> None:
    """Idle, both writers wake at least every 0.1 s (so close() is seen within it), and the message
    writer waits no longer than until the next flush or stats deadline, nor busy-polls before it
    (a fake monotonic clock: the deadline is 0.5 s, then 0.05 s away)."""
    now_s = [0.0]
    recorder = SessionRecorder(tmp_path / "idle.mcap", RecordConfig(flush_interval_s=0.5), vtf.SE3.identity(),
                               vtf.SE3.identity(), monotonic=lambda: now_s[0])
    messages, frames = watched(recorder)
    recorder.start()
    try:
        wait_for(lambda: len(messages.waits_s) >= 2 and len(frames.waits_s) >= 2, what="both writers idling")
        now_s[0] = 0.45  # the flush falls due in 0.05 s
        seen = len(messages.waits_s)
        wait_for(lambda: len(messages.waits_s) >= seen + 2, what="the message writer waiting again")
    finally:
        recorder.close()
    assert messages.waits_s[0] == 0.1 and messages.waits_s[-1] == pytest.approx(0.05)
    assert all(w == 0.1 or w == pytest.approx(0.05) for w in messages.waits_s), messages.waits_s
    assert set(frames.waits_s) == {0.1}


def test_a_message_queued_while_close_waits_for_the_frame_writer_is_written(tmp_path, monkeypatch) -> None:
    """close() while a depth frame is still being encoded (slow on a loaded machine): the message
    writer keeps taking messages until the frame writer is done, so the last zero sent meanwhile
    is in the file."""
    encoding, release = threading.Event(), threading.Event()
    depth_png = ch.depth_png

    def slow_depth_png(*args):
        encoding.set()
        assert release.wait(10)
        return depth_png(*args)

    monkeypatch.setattr(ch, "depth_png", slow_depth_png)
    path = tmp_path / "closing.mcap"
    recorder = SessionRecorder(path, RecordConfig(), vtf.SE3.identity(), vtf.SE3.identity())
    messages, _ = watched(recorder)
    recorder.start()
    recorder.on_rgbd(RgbdFrame(1.0, np.full((6, 8), 1.5, np.float32), 1.0, PinholeCamera.from_fov(1.0, 8, 6)))
    assert encoding.wait(5)
    closer = threading.Thread(target=recorder.close)
    closer.start()
    try:
        wait_for(recorder._stop.is_set, what="close() to stop the writers")
        seen = len(messages.waits_s)
        # Its wait that began after the stop ended empty-handed, and it waits again: still running.
        wait_for(lambda: len(messages.waits_s) >= seen + 2, what="the message writer to keep waiting")
        recorder.on_sent(SentCommand(VelocityCommand(0.0, 0.0), 0.0, "released", None))
    finally:
        release.set()
        closer.join(10)
    assert not closer.is_alive()
    stats = recorder.stats()
    assert stats["written"][ch.COMMAND] == 1 and stats["written"][ch.DEPTH] == 1
    assert [m["reason"] for _, _, m in Recording(path).messages([ch.COMMAND])] == ["released"]
