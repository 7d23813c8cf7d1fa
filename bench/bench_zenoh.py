"""The Zenoh link over loopback: command latency, fused rate, and recovery after the robot's kill -9.

The project's Zenoh test robot (tests/peers/zenoh_robot.py, its own process) publishes the real
Redwood RGB-D frames (../shared/fixtures, 16:9, --width x --height) as compressedDepth RVL + JPEG
with CameraInfo, odometry at 100 Hz, and prints the arrival time of every cmd_vel. This process
runs the product's ZenohLink, both sides clients of a Zenoh router opened here (`router` session),
odometry into a PoseBuffer and frames into the FusionPipeline worker (what `rf serve` runs).

Figures:
- command one-way: `send_velocity` → the robot's decoded arrival (same clock), p50/p99 over N moving
  commands at 20 Hz;
- command → odometry: `send_velocity` of a new speed → the first odometry carrying it back (the
  robot's 100 Hz odometry period included);
- fused Hz at the robot's camera rate, and the link's decode ms per camera message;
- kill -9: robot killed → link DISCONNECTED; robot restarted (its READY) → link CONNECTED.
The load (`/proc/loadavg`) is written beside the figures: on a shared 2-core machine they move.

    python bench/bench_zenoh.py [--seconds 10] [--camera-hz 15]   → bench/results/zenoh.json
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import select
import signal
import subprocess
import sys
import threading
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))

import viser.transforms as vtf  # noqa: E402
import zenoh  # noqa: E402

from rf.fusion import FusionConfig, FusionPipeline, PoseBuffer  # noqa: E402
from rf.links.base import LinkState, VelocityCommand  # noqa: E402
from rf.links.zenoh_link import ZenohLink, ZenohLinkConfig  # noqa: E402
from server.threaded import free_port  # noqa: E402

TOKEN = "rf/bench/robot/alive"
FIXTURES = pathlib.Path(os.environ.get("RF_FIXTURES", REPO.parent / "shared" / "fixtures"))


class Robot:
    def __init__(self, router: str, args: argparse.Namespace) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "peers.zenoh_robot", "--mode", "client", "--connect", router, "--token", TOKEN,
             "--fixtures", str(FIXTURES), "--odom-hz", "100", "--camera-hz", str(args.camera_hz),
             "--width", str(args.width), "--height", str(args.height)],
            cwd=REPO / "tests", stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
            env={**os.environ, "PYTHONPATH": str(REPO)})
        ready, _, _ = select.select([self.proc.stdout], [], [], 60.0)
        if not ready or self.proc.stdout.readline().strip() != "READY":
            raise SystemExit("the Zenoh test robot did not start")
        self.ready_s = time.monotonic()
        self.arrivals: list[tuple[float, float]] = []  # (time.time() at the robot, linear m/s)
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            if line.startswith("CMD "):
                _, t, v, _ = line.split()
                self.arrivals.append((float(t), float(v)))

    def kill(self) -> None:
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait()


def wait(predicate, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise SystemExit("timed out")
        time.sleep(0.001)


def percentile_ms(values: list[float], q: float) -> float:
    return round(float(np.percentile(np.asarray(values) * 1000.0, q)), 2)


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--camera-hz", type=float, default=15.0)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=360)
    parser.add_argument("--commands", type=int, default=100)
    args = parser.parse_args()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(zenoh.Config.from_json5(json.dumps(
        {"mode": "router", "listen": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}}})))
    robot = Robot(endpoint, args)
    link = ZenohLink(ZenohLinkConfig(connect=[endpoint], liveliness_key=TOKEN, command_timeout_ms=2000,
                                     depth_topic="/camera/depth/compressedDepth", color_topic="/camera/color/compressed",
                                     camera_info_topic="/camera/depth/camera_info", reconnect_min_s=0.05))
    poses = PoseBuffer(2.0, 2.0)
    odometry: list[tuple[float, float]] = []  # (monotonic arrival, linear m/s)
    link.odometry.subscribe(poses.add)
    link.odometry.subscribe(lambda o: odometry.append((time.monotonic(), o.linear_mps)))
    link.start()
    wait(lambda: link.connected, 20.0)

    # Command latency: distinct speeds, so each arrival and its odometry are matched unambiguously.
    one_way, to_odometry = [], []
    for i in range(args.commands):
        speed = round(0.001 * (i % 200 + 1), 3)
        sent_wall, sent_mono = time.time(), time.monotonic()
        link.send_velocity(VelocityCommand(speed, 0.0))
        deadline = sent_mono + 1.0
        while time.monotonic() < deadline and not (robot.arrivals and robot.arrivals[-1][1] == speed
                                                   and odometry and odometry[-1][1] == speed):
            time.sleep(0.0005)
        arrival = next((t for t, v in reversed(robot.arrivals) if v == speed), None)
        back = next((t for t, v in odometry if v == speed and t >= sent_mono), None)
        if arrival is not None:
            one_way.append(arrival - sent_wall)
        if back is not None:
            to_odometry.append(back - sent_mono)
        time.sleep(0.05)
    link.send_velocity(VelocityCommand.zero())

    # Fused rate from the robot's camera.
    pipeline = FusionPipeline(FusionConfig(), vtf.SE3.identity(), vtf.SE3.identity(), poses)
    pipeline.start()
    link.rgbd.subscribe(pipeline.submit)
    time.sleep(2.0)  # the first RVL decode compiles
    fused0, t0 = pipeline.stats.fused, time.monotonic()
    time.sleep(args.seconds)
    fused_hz = (pipeline.stats.fused - fused0) / (time.monotonic() - t0)
    uplink = link.uplink()

    # kill -9 and restart.
    robot.kill()
    killed_s = time.monotonic()
    wait(lambda: link.status.state is LinkState.DISCONNECTED, 10.0)
    noticed_s = time.monotonic() - killed_s
    robot = Robot(endpoint, args)
    wait(lambda: link.connected, 20.0)
    up_again_s = time.monotonic() - robot.ready_s
    time.sleep(0.2)
    first_after = robot.arrivals[0][1] if robot.arrivals else None

    result = {
        "load": open("/proc/loadavg").read().split()[:3],
        "robot": {"camera_hz": args.camera_hz, "size": [args.width, args.height], "odom_hz": 100, "transport": uplink.transport},
        "command_one_way_ms": {"p50": percentile_ms(one_way, 50), "p99": percentile_ms(one_way, 99), "n": len(one_way)},
        "command_to_odometry_ms": {"p50": percentile_ms(to_odometry, 50), "p99": percentile_ms(to_odometry, 99), "n": len(to_odometry)},
        "fused_hz": round(fused_hz, 2),
        "uplink_mbps": uplink.mbps and round(uplink.mbps, 2),
        "decode_ms_per_camera_message": uplink.decode_ms and round(uplink.decode_ms, 2),
        "kill9_noticed_ms": round(noticed_s * 1000.0, 1),
        "restart_ready_to_connected_ms": round(up_again_s * 1000.0, 1),
        "first_command_after_restart_mps": first_after,
    }
    pipeline.close()
    link.close()
    robot.kill()
    router.close()
    print(json.dumps(result, indent=2))
    out = REPO / "bench" / "results" / "zenoh.json"
    out.write_text(json.dumps(result, indent=2) + "\n")


if __name__ == "__main__":
    main()
