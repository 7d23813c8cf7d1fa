"""The recorder when it cannot keep up, over time: a slow sink and a fast camera for 10 minutes of
simulated time (a fake clock), and a sink that fails.

The writer must keep writing (an iterative loop: the old one recursed once per frame while behind
and died of RecursionError after minutes), flush on time however far behind it is, never drop
odometry, and count every dropped frame per channel in the file (a stats message each second and
the summary's `recorder` metadata). A failing sink is reported, not silent.
"""

from __future__ import annotations

import json
import logging
import pathlib
import threading
import time

import numpy as np
import pytest
import viser.transforms as vtf

from rf.camera import PinholeCamera
from rf.config import parse_config
from rf.links.base import Odometry, RgbdFrame
from rf.record import channels as ch
from rf.record.config import RecordConfig
from rf.record.reader import Recording
from rf.record.recorder import SessionRecorder
from rf.record.sinks import McapSink
from server.runtime import Runtime
from support import wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent
SIM_S = 600.0  # ten minutes of simulated time
CAMERA_HZ, ODOM_HZ = 30.0, 20.0
WRITE_S = 0.01  # the slow disk: every message takes 10 ms (odometry alone needs 0.6 of each second)


class FakeClock:
    def __init__(self) -> None:
        self.t_s = 0.0

    def __call__(self) -> float:
        return self.t_s


class SlowSink(McapSink):
    """An MCAP file on a slow disk: each write takes `WRITE_S` of the fake clock, during which the
    camera and odometry keep producing (`produce`, the link's threads)."""

    def __init__(self, path: pathlib.Path, clock: FakeClock) -> None:
        super().__init__(path, chunk_size_bytes=1 << 20)
        self.clock = clock
        self.produce = lambda: None

    def _write(self, channel, data, log_ns, publish_ns):
        self.clock.t_s += WRITE_S
        self.produce()
        super()._write(channel, data, log_ns, publish_ns)


@pytest.mark.timeout(600)
def test_a_slow_sink_and_a_fast_camera_for_ten_minutes(tmp_path):
    clock = FakeClock()
    sink = SlowSink(tmp_path / "behind.mcap", clock)
    config = RecordConfig(frame_queue=8)
    recorder = SessionRecorder(None, config, vtf.SE3.identity(), vtf.SE3.identity(), clock=clock,
                               link_clock=clock, monotonic=clock, sink=sink)
    camera = PinholeCamera.from_fov(1.0, 8, 6)
    depth = np.full((6, 8), 1.5, np.float32)
    produced = {"frames": 0, "odometry": 0}

    def produce() -> None:  # what the camera and odometry threads hand over up to now
        if clock.t_s >= SIM_S:
            return
        while produced["frames"] / CAMERA_HZ <= clock.t_s:
            recorder.on_rgbd(RgbdFrame(produced["frames"] / CAMERA_HZ, depth, 1.0, camera))
            produced["frames"] += 1
        while produced["odometry"] / ODOM_HZ <= clock.t_s:
            t_s = produced["odometry"] / ODOM_HZ
            recorder.on_odometry(Odometry(t_s, vtf.SE3.from_translation(np.array([0.01 * t_s, 0.0, 0.0]))))
            produced["odometry"] += 1

    sink.produce = produce
    recorder.start(thread=False)  # the writer's loop, run here on the fake clock
    while clock.t_s < SIM_S:
        produce()
        assert recorder.write_pending(), recorder.stats()["error"]
        clock.t_s += 0.001  # idle (never, while behind)
    stats = recorder.close()

    assert stats["error"] is None
    assert stats["written"][ch.ODOM] == produced["odometry"]  # never dropped
    dropped = stats["dropped"][ch.DEPTH]
    assert dropped > 0.1 * produced["frames"]  # the writer was behind the whole time
    assert stats["written"][ch.DEPTH] + dropped == produced["frames"]
    intervals = np.array(recorder.flush_intervals_s)
    assert len(intervals) >= SIM_S / 1.0 and intervals.max() <= 1.0  # flushed at least every second
    # Late by at most the stats messages and one message (odometry: 3 writes) written after it fell due.
    assert intervals.max() <= config.flush_interval_s + 6 * WRITE_S + 1e-9
    # What a kill would lose of the odometry: its oldest receipt in a chunk to the chunk's flush
    # (the writer behind the whole time: the wait in the queue included).
    at_risk = np.array(recorder.at_risk_s)
    assert len(at_risk) == len(intervals) and at_risk.max() <= 1.0
    rec = Recording(tmp_path / "behind.mcap")
    assert rec.complete
    stats_at = [(t * 1e-9, m) for _, t, m in rec.messages([ch.STATS])]
    per_second = [m for _, m in stats_at]
    gaps = np.diff([t for t, _ in stats_at])
    assert len(per_second) >= SIM_S / 1.1 and gaps.max() <= 1.0 + 6 * WRITE_S + 1e-9  # each second, behind or not
    drops = [m["dropped"].get(ch.DEPTH, 0) for m in per_second]
    assert drops == sorted(drops) and 0 < drops[-1] <= dropped  # counted as they happened
    assert per_second[-1]["max_flush_interval_s"] <= 1.0 and per_second[-1]["max_chunk_bytes"] > 0
    summary = rec.metadata()
    assert int(summary[f"dropped {ch.DEPTH}"]) == dropped and int(summary[f"written {ch.ODOM}"]) == produced["odometry"]
    assert float(summary["max_flush_interval_s"]) == pytest.approx(intervals.max())
    last_odom = max(t for _, t, _ in rec.messages([ch.ODOM]))
    assert last_odom * 1e-9 > SIM_S - 2.0  # it never stopped
    (REPO / "bench" / "results").mkdir(exist_ok=True)
    (REPO / "bench" / "results" / "recorder_behind.json").write_text(json.dumps({
        "sim_s": SIM_S, "write_s_per_message": WRITE_S, "frames": produced["frames"], "dropped_depth": dropped,
        "odometry": produced["odometry"], "flushes": len(intervals), "flush_interval_s_max": float(intervals.max()),
        "flush_interval_s_median": float(np.median(intervals)),
        "at_risk_s_max": float(at_risk.max()), "at_risk_s_median": float(np.median(at_risk)),
        "chunk_bytes_median": int(np.median(recorder.chunk_bytes)), "chunk_bytes_max": int(max(recorder.chunk_bytes)),
    }, indent=1))


class FailingSink(McapSink):
    """A disk that fills up after `ok` messages."""

    def __init__(self, path: pathlib.Path, ok: int) -> None:
        super().__init__(path, chunk_size_bytes=1 << 20)
        self.ok = ok

    def _write(self, channel, data, log_ns, publish_ns):
        if self.ok <= 0:
            raise OSError(28, "No space left on device")
        self.ok -= 1
        super()._write(channel, data, log_ns, publish_ns)


def test_a_failing_recorder_reports_itself_and_the_callers_carry_on(tmp_path, caplog):
    failures: list[str] = []
    recorder = SessionRecorder(None, RecordConfig(), vtf.SE3.identity(), vtf.SE3.identity(),
                               sink=FailingSink(tmp_path / "full.mcap", ok=30), on_failure=failures.append)
    recorder.start()
    for i in range(100):
        recorder.on_odometry(Odometry(float(i), vtf.SE3.identity()))  # never blocks, never raises
    wait_for(lambda: failures, what="the failure report")
    recorder.close()
    assert "No space left on device" in failures[0] and len(failures) == 1
    assert "No space left on device" in recorder.stats()["error"] and not recorder.stats()["recording"]
    assert any(r.levelno == logging.ERROR and "No space left" in r.getMessage() for r in caplog.records)


def test_the_runtime_shows_a_failed_recorder_as_an_event(tmp_path, monkeypatch):
    def full(self, channel, data, log_ns, publish_ns):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(McapSink, "_write", full)
    config = parse_config({"link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
                           "scene": {"enabled": False}, "record": {"dir": str(tmp_path)}}, REPO / "configs")
    runtime = Runtime(config, with_viewer=False)
    runtime.recording.start("full")
    runtime.link.odometry.publish(Odometry(1.0, vtf.SE3.identity()))
    event = wait_for(lambda: next((e for e in list(runtime.events) if e.kind == "recorder_failed"), None),
                     what="the recorder_failed event")
    assert "No space left on device" in event.message
    assert "No space left on device" in runtime.recording.status()["error"]
    runtime.recording.stop()


ENCODE_S = 1.5  # one frame's JPEG + PNG encoding on a loaded machine (measured up to ~1 s at load 35)


def test_flushes_and_odometry_do_not_wait_for_a_slow_frame_encode(tmp_path, monkeypatch):
    """Real threads and clocks: each depth frame's encoding burns `ENCODE_S` of Python (holding the
    GIL between switches, as a loaded machine's encode does) while odometry comes at 20 Hz. The file
    is flushed on its deadlines all the same, and what a kill would lose of the odometry (at risk:
    a chunk's oldest receipt to its flush) stays within the flush interval plus the scheduling noise
    this machine shows meanwhile (a thread that sleeps 10 ms at a time, measuring how late it wakes).
    The old single writer flushed between frames: at risk ≥ ENCODE_S."""
    real_depth_png = ch.depth_png

    def slow_depth_png(*args):
        end = time.perf_counter() + ENCODE_S
        while time.perf_counter() < end:
            pass
        return real_depth_png(*args)

    monkeypatch.setattr(ch, "depth_png", slow_depth_png)
    config = RecordConfig(frame_queue=2, flush_interval_s=0.5)
    recorder = SessionRecorder(tmp_path / "slow-encode.mcap", config, vtf.SE3.identity(), vtf.SE3.identity())
    camera = PinholeCamera.from_fov(1.0, 8, 6)
    depth = np.full((6, 8), 1.5, np.float32)
    stop = threading.Event()
    late_s: list[float] = []

    def probe() -> None:  # this machine's wake-up lateness while the test runs
        while not stop.is_set():
            t0 = time.perf_counter()
            time.sleep(0.01)
            late_s.append(time.perf_counter() - t0 - 0.01)

    def produce() -> None:
        i = 0
        while not stop.is_set():
            recorder.on_odometry(Odometry(time.time(), vtf.SE3.from_translation(np.array([0.001 * i, 0.0, 0.0]))))
            if i % 2 == 0:
                recorder.on_rgbd(RgbdFrame(time.time(), depth, 1.0, camera))
            i += 1
            time.sleep(0.05)

    recorder.start()
    threads = [threading.Thread(target=probe), threading.Thread(target=produce)]
    for thread in threads:
        thread.start()
    time.sleep(6.0)
    stop.set()
    for thread in threads:
        thread.join()
    stats = recorder.close()

    assert stats["error"] is None and stats["written"][ch.DEPTH] >= 2 and stats["dropped"][ch.DEPTH] > 0
    noise_s = max(late_s)
    bound_s = config.flush_interval_s + 2 * noise_s + 0.1
    assert max(recorder.at_risk_s) <= bound_s, (recorder.at_risk_s, noise_s)
    assert max(recorder.flush_intervals_s) <= bound_s, (recorder.flush_intervals_s, noise_s)
    assert len(recorder.flush_intervals_s) >= 6.0 / bound_s - 2
    # Frames: at most the queue's wait (the oldest are dropped), one encode and a flush interval.
    assert max(recorder.frame_at_risk_s) <= (config.frame_queue + 1) * ENCODE_S + bound_s
    rec = Recording(tmp_path / "slow-encode.mcap")
    assert float(rec.metadata()["max_at_risk_s"]) == pytest.approx(max(recorder.at_risk_s))


def test_a_late_writer_records_the_correction_shown_with_each_sample(tmp_path):
    """The writer gets to an odometry sample after the localiser moved on: its `/robot/pose` and
    map → odom are still the correction the operator saw with it (taken on receipt)."""
    corrections = [vtf.SE3.from_translation(np.array([0.5, 0.0, 0.0]))]
    recorder = SessionRecorder(tmp_path / "late.mcap", RecordConfig(), lambda: corrections[-1], vtf.SE3.identity())
    recorder.start(thread=False)
    recorder.on_odometry(Odometry(1.0, vtf.SE3.from_translation(np.array([1.0, 0.0, 0.0]))))
    corrections.append(vtf.SE3.from_translation(np.array([0.9, 0.0, 0.0])))  # the localiser moves on ...
    assert recorder.write_pending()  # ... before the writer writes the sample
    recorder.close()
    poses = [m for _, _, m in Recording(tmp_path / "late.mcap").messages([ch.ROBOT_POSE])]
    assert [p.pose.position.x for p in poses] == [pytest.approx(1.5)]


class FailingFrameSink(McapSink):
    """A sink whose frames fail to write (the frame writer's own failure), the small messages fine."""

    def write_proto(self, topic, message, log_ns, publish_ns):
        if topic == ch.DEPTH:
            raise OSError(5, "Input/output error")
        return super().write_proto(topic, message, log_ns, publish_ns)


def test_a_failing_frame_writer_stops_the_message_writer_too_and_nothing_queues_after(tmp_path, caplog):
    """The frame writer fails: it is reported once, the message writer stops as well (no more
    odometry written, no more flushes), and what the listeners give afterwards is not kept (no
    writer would ever drain it)."""
    failures: list[str] = []
    recorder = SessionRecorder(None, RecordConfig(), vtf.SE3.identity(), vtf.SE3.identity(),
                               sink=FailingFrameSink(tmp_path / "frames.mcap", chunk_size_bytes=1 << 20),
                               on_failure=failures.append)
    recorder.start()
    camera = PinholeCamera(fx=50.0, fy=50.0, cx=16.0, cy=12.0, width=32, height=24)
    recorder.on_odometry(Odometry(0.0, vtf.SE3.identity()))
    wait_for(lambda: recorder.stats()["written"].get(ch.ODOM), what="the first odometry written")
    recorder.on_rgbd(RgbdFrame(1.0, np.ones((24, 32), np.float32), 1.0, camera))
    wait_for(lambda: failures, what="the frame writer's failure report")
    wait_for(lambda: not recorder._thread.is_alive() and not recorder._frame_thread.is_alive(),
             what="both writers stopped")
    written, flushes = recorder.stats()["written"], recorder.stats()["flushes"]
    for i in range(50):
        recorder.on_odometry(Odometry(2.0 + i, vtf.SE3.identity()))
        recorder.on_rgbd(RgbdFrame(2.0 + i, np.ones((24, 32), np.float32), 1.0, camera))
    assert recorder._messages.qsize() == 0 and recorder._frames.qsize() == 0
    recorder.close()
    assert len(failures) == 1 and "Input/output error" in failures[0]
    assert recorder.stats()["written"] == written and recorder.stats()["flushes"] == flushes
    assert "Input/output error" in recorder.stats()["error"] and not recorder.stats()["recording"]
    assert any(r.levelno == logging.ERROR and "Input/output error" in r.getMessage() for r in caplog.records)
