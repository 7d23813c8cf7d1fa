"""`SimLink` behind the `RobotLink` interface: manual stepping (deterministic) and its own threads."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from rf.frames import camera_mount
from rf.links.base import LinkDown, LinkState, RobotLink, VelocityCommand
from rf.sim.config import SimLinkConfig
from rf.sim.link import SimLink

MOUNT = camera_mount(0.08, 0.0, 0.16)
SMALL_CAMERA = {"width": 64, "height": 36}


class Recorder:
    def __init__(self, link: RobotLink) -> None:
        self.lock = threading.Lock()
        self.got: dict[str, list] = {name: [] for name in ("odometry", "rgbd", "battery", "events", "status_changed")}
        for name in self.got:
            getattr(link, name).subscribe(lambda msg, name=name: self._add(name, msg))

    def _add(self, name, msg):
        with self.lock:
            self.got[name].append(msg)

    def count(self, name):
        with self.lock:
            return len(self.got[name])


def test_manual_stepping_publishes_everything_deterministically():
    link = SimLink(SimLinkConfig(manual_step=True, camera=SMALL_CAMERA), MOUNT)
    assert isinstance(link, RobotLink)
    rec = Recorder(link)
    with pytest.raises(LinkDown):
        link.send_velocity(VelocityCommand(0.1, 0.0))
    link.start()
    assert link.status.state is LinkState.CONNECTED
    link.send_velocity(VelocityCommand(1.0, 0.0))  # clamped to 0.21 m/s like the board
    for _ in range(100):
        link.step(0.01)
    # One sample at the first step, then one per period: 50 Hz, 30 Hz, 1 Hz over one second.
    assert (rec.count("odometry"), rec.count("rgbd"), rec.count("battery")) == (51, 31, 2)
    frame = rec.got["rgbd"][-1]
    assert frame.depth.shape == (36, 64) and frame.color.shape == (36, 64, 3)
    assert frame.stamp_s == pytest.approx(rec.got["odometry"][-1].stamp_s, abs=0.02)
    assert rec.got["odometry"][-1].linear_mps == pytest.approx(0.21)
    x, _, _ = link.true_pose().translation()
    assert x == pytest.approx(-1.5 + 0.21 * 1.0 - 0.5 * 0.21**2 / 0.5, abs=1e-3)  # ramp at 0.5 m/s², then cruise
    route, goals, index = link.goals()
    assert route == "A" and [g.name for g in goals] == ["T1", "T2", "T3"] and index == 0
    link.select_route("B")
    assert link.goals()[0] == "B"
    link.close()
    assert link.status.state is LinkState.CLOSED
    with pytest.raises(LinkDown):
        link.send_velocity(VelocityCommand(0.1, 0.0))
    link.close()  # idempotent


def test_threads_run_on_the_wall_clock_and_stop_on_close():
    link = SimLink(SimLinkConfig(camera=SMALL_CAMERA, odometry={"latency_s": 0.05}), MOUNT)
    rec = Recorder(link)
    with pytest.raises(RuntimeError, match="manual_step"):
        link.step(0.01)
    link.start()
    link.send_velocity(VelocityCommand(0.1, 0.5))
    time.sleep(0.6)
    link.close()
    assert rec.count("odometry") >= 10 and rec.count("rgbd") >= 5 and rec.count("battery") >= 1
    now = time.time()
    for odom in rec.got["odometry"]:
        assert now - 5.0 < odom.stamp_s < now  # time.time() stamps
    stamps = [o.stamp_s for o in rec.got["odometry"]]
    assert stamps == sorted(stamps)
    n = rec.count("odometry")
    time.sleep(0.1)
    assert rec.count("odometry") == n  # nothing after close
    assert not any(t.is_alive() for t in link._threads)
    assert link.T_world_odom.translation() == pytest.approx(np.array([-1.5, 0.7, 0.0]))
    assert [s.state for s in rec.got["status_changed"]] == [LinkState.CONNECTED, LinkState.CLOSED]
