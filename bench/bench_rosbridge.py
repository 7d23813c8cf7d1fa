"""Decode throughput of HD720 RGB-D over rosbridge: JSON (base64) against CBOR.

Builds what rosbridge_server sends for a 1280×720 16UC1 depth image and a 1280×720 rgb8 colour
image (JSON: uint8[] as base64 text; CBOR: raw byte strings, float64[] as typed arrays), then feeds
the frames through `RosbridgeLink.handle_frame` — the exact path of the link's reader: frame
decode → message conversion → depth/colour pairing → `RgbdFrame` published. Encoding (the robot's
side) and the websocket transport are outside the timing.

Images: a real Redwood RGB-D frame from the shared fixtures, scaled to 1280×720. A third mode
sends the colour as a JPEG CompressedImage (what the ZED config uses), to show the JPEG decode cost.
Reports frames (pairs) per second on one core and CPU time per pair, median of repetitions.
Target: CBOR keeps up with 30 fps using under a third of one core (< 11 ms CPU per pair).
The machine is shared and noisy: figures vary run to run by tens of percent.

    .venv/bin/python bench/bench_rosbridge.py [--pairs 20] [--repeats 5]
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

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))  # the fake server's encoders are rosbridge's conventions

from peers.rosbridge_server import encode  # noqa: E402

from rf.links import ros_messages as rm  # noqa: E402
from rf.links.base import RgbdFrame  # noqa: E402
from rf.links.rosbridge import RosbridgeLink, RosbridgeLinkConfig  # noqa: E402

WIDTH, HEIGHT = 1280, 720
FIXTURES = REPO.parent / "shared" / "fixtures" / "rgbd" / "redwood"
DEPTH, COLOR, INFO = "/zed/depth", "/zed/rgb", "/zed/camera_info"


def real_images() -> tuple[np.ndarray, np.ndarray]:
    """A real Redwood RGB-D frame (640×480) scaled to HD720: (depth (720, 1280) uint16 mm, rgb (720, 1280, 3))."""
    depth = cv2.imread(str(FIXTURES / "depth" / "00000.png"), cv2.IMREAD_UNCHANGED)
    bgr = cv2.imread(str(FIXTURES / "color" / "00000.jpg"), cv2.IMREAD_COLOR)
    if depth is None or bgr is None:
        raise SystemExit(f"the Redwood fixture frames are missing under {FIXTURES}")
    depth = cv2.resize(depth, (WIDTH, HEIGHT), interpolation=cv2.INTER_NEAREST)
    rgb = cv2.resize(bgr, (WIDTH, HEIGHT), interpolation=cv2.INTER_LINEAR)[:, :, ::-1]
    return depth.astype(np.uint16), np.ascontiguousarray(rgb)


def frames_for(mode: str, pairs: int) -> tuple[str | bytes, list[str | bytes]]:
    """(CameraInfo frame, alternating colour/depth frames) as rosbridge would send them.

    mode: "json" (base64 rgb8), "cbor" (raw rgb8), "cbor_jpeg" (colour as a JPEG CompressedImage).
    """
    compression = "none" if mode == "json" else "cbor"
    depth, rgb = real_images()
    jpeg = cv2.imencode(".jpg", rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 80])[1].tobytes()
    fx = WIDTH / (2 * np.tan(np.radians(42.5)))
    info = {"header": {"stamp": rm.ros_stamp(0.0, 2), "frame_id": "zed_left_camera_optical_frame"},
            "height": HEIGHT, "width": WIDTH, "distortion_model": "plumb_bob",
            "k": np.array([fx, 0, WIDTH / 2, 0, fx, HEIGHT / 2, 0, 0, 1.0]), "d": np.zeros(5),
            "r": np.eye(3).reshape(-1), "p": np.zeros(12)}
    out = []
    t0 = time.time()
    for i in range(pairs):
        header = {"stamp": rm.ros_stamp(t0 + i / 30.0, 2), "frame_id": "zed_left_camera_optical_frame"}
        if mode == "cbor_jpeg":
            color_msg = {"header": header, "format": "rgb8; jpeg compressed bgr8", "data": jpeg}
        else:
            color_msg = {"header": header, "height": HEIGHT, "width": WIDTH, "encoding": "rgb8", "is_bigendian": 0,
                         "step": WIDTH * 3, "data": rgb.tobytes()}
        out.append(encode({"op": "publish", "topic": COLOR, "msg": color_msg}, compression))
        out.append(encode({"op": "publish", "topic": DEPTH, "msg": {
            "header": header, "height": HEIGHT, "width": WIDTH, "encoding": "16UC1", "is_bigendian": 0,
            "step": WIDTH * 2, "data": depth.tobytes()}}, compression))
    return encode({"op": "publish", "topic": INFO, "msg": info}, compression), out


def run(mode: str, pairs: int, repeats: int) -> dict:
    info, frames = frames_for(mode, pairs)
    link = RosbridgeLink(RosbridgeLinkConfig(depth_topic=DEPTH, color_topic=COLOR, camera_info_topic=INFO, odom_topic=None, battery_topic=None))
    got: list[RgbdFrame] = []
    link.rgbd.subscribe(got.append)
    link.handle_frame(info)
    cpu_ms, fps = [], []
    for _ in range(repeats):
        got.clear()
        wall0, cpu0 = time.perf_counter(), time.thread_time()
        for frame in frames:
            link.handle_frame(frame)
        cpu, wall = time.thread_time() - cpu0, time.perf_counter() - wall0
        # Every pair must come out whole, or the figure would flatter a broken decoder.
        assert link.bad_messages == 0 and len(got) >= pairs - 1 and got[-1].color is not None, (mode, len(got))
        cpu_ms.append(1000.0 * cpu / len(got))
        fps.append(len(got) / wall)
    frame_mb = sum(len(f) for f in frames[:2]) / 1e6
    return {
        "cpu_ms_per_pair_median": round(statistics.median(cpu_ms), 2),
        "cpu_ms_per_pair_all": [round(v, 2) for v in cpu_ms],
        "pairs_per_s_one_core_median": round(statistics.median(fps), 1),
        "core_fraction_at_30fps": round(statistics.median(cpu_ms) * 30 / 1000.0, 3),
        "wire_mb_per_pair": round(frame_mb, 2),
    }


def cpu_model() -> str:
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.machine()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    results = {mode: run(mode, args.pairs, args.repeats) for mode in ("json", "cbor", "cbor_jpeg")}
    json_ms, cbor_ms = results["json"]["cpu_ms_per_pair_median"], results["cbor"]["cpu_ms_per_pair_median"]
    summary = {
        "benchmark": "rosbridge RGB-D decode, 1280x720 16UC1 depth + rgb8 colour",
        "pairs_per_repeat": args.pairs,
        "repeats": args.repeats,
        "machine": f"{cpu_model()}, {os.cpu_count()} cores shared with other jobs (noisy)",
        "images": "Redwood fixture frame 00000 scaled to 1280x720 (real content)",
        "json_base64": results["json"],
        "cbor": results["cbor"],
        "cbor_with_jpeg_colour": results["cbor_jpeg"],
        "cbor_speedup_cpu": round(json_ms / cbor_ms, 2),
        "target": "CBOR < 11 ms CPU per pair (30 fps in under a third of a core)",
        "cbor_meets_target": cbor_ms < 11.0,
    }
    print(json.dumps(summary, indent=2))
    out = REPO / "bench" / "results" / "rosbridge.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
