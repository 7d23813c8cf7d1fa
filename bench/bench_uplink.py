"""The robot → server uplink: camera frames over a 20 Mbit/s link with a 20 ms round trip, per transport.

Runs in a private user + network namespace (`unshare -rn`, re-executed automatically), so the
shaping touches nothing else — the robot → server leg shaped as bench_remote_link.py shapes the
browser leg. There, on the loopback: the project's rosbridge test peer (tests/peers/rosbridge_server.py)
publishing the real Redwood RGB-D frames (../shared/fixtures, cropped to 16:9 and scaled) at 30 Hz
with JPEG colour (quality 80, compressed_image_transport's default), a delaying TCP proxy in front
of it (tests/peers/delay_proxy.py, 10 ms each way, in its own process), and `tc` (htb) limiting
the proxy's traffic to 20 Mbit/s each way with a 100-packet queue (MTU 1500). The server side is
this process: the rosbridge link with a shipped robot config (configs/turtlebot3_rosbridge.yaml:
CBOR, throttle, back-pressure) pointed at the peer, odometry into a PoseBuffer, frames into the
FusionPipeline worker (1 cm voxels, 2.5 m range) — what `rf serve` runs for a robot, minus the views.

Per case: uplink Mbit/s, fused Hz, frame age on arrival p50/p99, the throttle back-pressure settled
on, server CPU ms per received frame (this process: decode + fusion + the link's I/O), and the
point error against the raw frame (Chamfer p95, computed offline on the same frames: lossless
transports must be exact), with the load and a machine probe (a fixed decode, timed just before
the case: the shared machine's speed then) beside each case, and its fused rate over the raw HD720
case's of the same run. Also: RVL decode of an HD720 frame alone (500 times: min and median), and the voxel fill
of 640x360 against HD720 depth at 1 cm voxels and 2.5 m range (the simulator's maze, ten poses).

    python bench/bench_uplink.py [--seconds 20] [--quick]   → bench/results/uplink.json
"""

from __future__ import annotations

import json
import math
import os
import pathlib
import select
import signal
import subprocess
import sys
import time

import numpy as np

import shaped_link
from shaped_link import REPO, link_description, pct, shape_loopback, unshape_loopback

from peers.rosbridge_server import redwood_frames  # noqa: E402
from rf.camera import PinholeCamera  # noqa: E402
from rf.config import load_config  # noqa: E402
from rf.fusion.camera_model import backproject  # noqa: E402
from rf.fusion.pipeline import FusionPipeline  # noqa: E402
from rf.fusion.pose_buffer import PoseBuffer  # noqa: E402
from rf.links import compressed_depth, rvl  # noqa: E402
from rf.links.base import RgbdFrame  # noqa: E402
from rf.links.rosbridge import RosbridgeLink  # noqa: E402
from server.threaded import free_port  # noqa: E402

REMOTE_IP = "10.200.0.2"
ONE_WAY_S = 0.010
CONFIG = REPO / "configs" / "turtlebot3_rosbridge.yaml"
FIXTURES = pathlib.Path(os.environ.get("RF_FIXTURES", REPO.parent / "shared" / "fixtures"))
if not FIXTURES.is_dir():
    FIXTURES = pathlib.Path("/work/shared/fixtures")
HD720, DOWNSCALED = (1280, 720), (640, 360)
# (name, depth transport, resolution, the config's throttle?) — "shipped" is the shipped config as is.
CASES = [
    ("raw HD720", "raw", HD720, False),
    ("PNG HD720", "png", HD720, False),
    ("RVL HD720", "rvl", HD720, False),
    ("RVL 640x360", "rvl", DOWNSCALED, False),
    ("PNG 640x360", "png", DOWNSCALED, False),
    ("PNG 640x360, shipped config (15 Hz)", "png", DOWNSCALED, True),
]


def start_proxy(listen_port: int, target_port: int) -> subprocess.Popen:
    """The delay line in a process of its own (not under this process's GIL), importing only the proxy."""
    code = ("import asyncio, sys; from peers.delay_proxy import DelayProxy\n"
            "async def main():\n"
            f"    await DelayProxy({REMOTE_IP!r}, {listen_port}, {target_port}, {ONE_WAY_S}).start()\n"
            "    await asyncio.Event().wait()\n"
            "asyncio.run(main())\n")
    return subprocess.Popen([sys.executable, "-c", code], cwd=REPO / "tests", stderr=subprocess.DEVNULL)


def wait_listening(host: str, port: int, timeout_s: float = 120.0) -> None:
    """Until something accepts on host:port (a spawned process takes seconds to start on a busy machine)."""
    import socket

    deadline = time.monotonic() + timeout_s
    while True:
        try:
            socket.create_connection((host, port), timeout=1.0).close()
            return
        except OSError:
            if time.monotonic() > deadline:
                raise RuntimeError(f"nothing listens on {host}:{port}") from None
            time.sleep(0.1)


def start_peer(codec: str, size: tuple[int, int]) -> tuple[subprocess.Popen, int]:
    peer = subprocess.Popen(
        [sys.executable, "-m", "peers.rosbridge_server", "--port", "0", "--depth-source", "redwood",
         "--fixtures", str(FIXTURES), "--width", str(size[0]), "--height", str(size[1]), "--camera-hz", "30",
         "--odom-hz", "30", "--color", "jpeg", "--jpeg-quality", "80", "--depth-codec", codec if codec != "raw" else "png",
         "--camera-frame", "camera_optical_frame", "--max-size", str(64 * 1024 * 1024)],
        cwd=REPO / "tests", stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )
    ready, _, _ = select.select([peer.stdout], [], [], 30.0)
    line = peer.stdout.readline() if ready else ""
    if not line.startswith("LISTENING"):
        peer.kill()
        raise RuntimeError(f"the rosbridge peer did not start ({line!r})")
    return peer, int(line.split()[1])


def one_case(name: str, codec: str, size: tuple[int, int], shipped_throttle: bool, seconds: float) -> dict:
    config = load_config(CONFIG)
    peer, peer_port = start_peer(codec, size)
    target = free_port()
    shape_loopback(target)
    proxy = start_proxy(target, peer_port)
    wait_listening(REMOTE_IP, target)
    depth_topic = "/camera/depth/image" if codec == "raw" else "/camera/depth/image/compressedDepth"
    link_config = config.link.model_copy(update={
        "url": f"ws://{REMOTE_IP}:{target}", "depth_topic": depth_topic, "camera_info_topic": "/camera/depth/camera_info",
        "color_topic": "/camera/color/image/compressed", "tf_static_topic": None,
        "throttle_ms": config.link.throttle_ms if shipped_throttle else 0, "connect_timeout_s": 10.0,
    })
    link = RosbridgeLink(link_config)
    poses = PoseBuffer(config.fusion.pose_buffer_s, config.fusion.pose_max_gap_s)
    T_base_camera = config.robot.camera_mount.T_base_camera()
    fusion = FusionPipeline(config.fusion, T_base_camera, config.robot.start_pose.T_world_odom(), poses)
    received: list[tuple[float, float]] = []  # (monotonic, age s) of each frame emitted by the link
    fused: list[tuple[float, float, float]] = []  # (monotonic, age s when fused, processing s)
    sizes: list[tuple[float, int]] = []
    link.odometry.subscribe(poses.add)
    link.rgbd.subscribe(lambda f: received.append((time.monotonic(), time.time() - f.stamp_s)))
    link.rgbd.subscribe(fusion.submit)
    fusion.clouds.subscribe(lambda c: fused.append((time.monotonic(), time.time() - c.stamp_s, c.processing_s)))
    original = link.handle_frame
    link.handle_frame = lambda frame: (sizes.append((time.monotonic(), len(frame))), original(frame))[1]  # type: ignore[method-assign]
    fusion.start()
    link.start()
    try:
        deadline = time.monotonic() + 60
        while not link.connected and time.monotonic() < deadline:
            time.sleep(0.05)
        if not link.connected:
            raise RuntimeError(f"{name}: the link did not connect ({link.status.detail})")
        warm_s = 4.0  # connect, first frames, back-pressure settling
        time.sleep(warm_s)
        t0, cpu0 = time.monotonic(), time.process_time()
        time.sleep(seconds)
        t1, cpu1 = time.monotonic(), time.process_time()
        throttle_ms = link.backpressure.throttle_ms
        uplink = link.uplink()
    finally:
        link.close()
        fusion.close()
        proxy.kill()
        proxy.wait(timeout=5)
        peer.send_signal(signal.SIGKILL)
        peer.wait(timeout=5)
        unshape_loopback()
    window = t1 - t0
    got = [age for t, age in received if t0 <= t < t1]
    done = [(age, proc) for t, age, proc in fused if t0 <= t < t1]
    return {
        "case": name, "transport": uplink.transport, "depth_size": list(size),
        "uplink_mbps": sum(n for t, n in sizes if t0 <= t < t1) * 8 / 1e6 / window,
        "received_hz": len(got) / window, "fused_hz": len(done) / window,
        "frame_age_p50_ms": pct([a * 1e3 for a in got], 50), "frame_age_p99_ms": pct([a * 1e3 for a in got], 99),
        "fused_age_p50_ms": pct([a * 1e3 for a, _ in done], 50),
        "throttle_ms_at_end": throttle_ms, "configured_throttle_ms": link_config.throttle_ms,
        "server_cpu_ms_per_frame": (cpu1 - cpu0) * 1e3 / max(1, len(got)),
        "fusion_ms_per_frame": float(np.mean([p for _, p in done]) * 1e3) if done else None,
        "decode_ms_per_frame": uplink.decode_ms,
    }


def chamfer_p95_m(a: np.ndarray, b: np.ndarray, samples: int = 50_000) -> float:
    """p95 of the nearest-neighbour distances both ways between (N, 3) and (M, 3) point sets
    (each way from `samples` random points of one set to the whole other set)."""
    from scipy.spatial import cKDTree

    if len(a) == 0 or len(b) == 0:
        return math.inf
    rng = np.random.default_rng(0)
    da, _ = cKDTree(b).query(a[rng.choice(len(a), min(samples, len(a)), replace=False)])
    db, _ = cKDTree(a).query(b[rng.choice(len(b), min(samples, len(b)), replace=False)])
    return float(np.percentile(np.concatenate([da, db]), 95))


def camera_points(depth: np.ndarray, scale: float, camera: PinholeCamera, max_range_m: float = 2.5) -> np.ndarray:
    z = depth.astype(np.float32) * np.float32(scale)
    z[~np.isfinite(z) | (z > max_range_m)] = 0
    points = backproject(z, camera).reshape(-1, 3)
    return points[points[:, 2] > 0]


def redwood_camera(size: tuple[int, int]) -> PinholeCamera:
    _, _, fx, cx, cy = redwood_frames(str(FIXTURES), *size)
    return PinholeCamera(fx=fx, fy=fx, cx=cx, cy=cy, width=size[0], height=size[1])


def point_errors() -> dict:
    """Each case's depth against the raw HD720 frame, as camera points (the same two frames)."""
    raw_depths, _, *_ = redwood_frames(str(FIXTURES), *HD720)
    small_depths, _, *_ = redwood_frames(str(FIXTURES), *DOWNSCALED)
    cam_hd, cam_small = redwood_camera(HD720), redwood_camera(DOWNSCALED)
    out: dict[str, dict] = {}
    for name, codec, size, _ in CASES:
        same = next((out[n] for n, c, sz, _ in CASES if n in out and c == codec and sz == size), None)
        if same is not None:  # the shipped case: the same frames as its transport's
            out[name] = same
            continue
        errors, exact = [], True
        for raw, small in zip(raw_depths, small_depths):
            source = raw if size == HD720 else small
            if codec == "raw":
                decoded, scale = source, 0.001
            else:
                decoded, scale = compressed_depth.decode(*compressed_depth.encode(source, codec))
            exact = exact and size == HD720 and np.array_equal(decoded, raw)
            points = camera_points(decoded, scale, cam_hd if size == HD720 else cam_small)
            errors.append(0.0 if exact else chamfer_p95_m(points, camera_points(raw, 0.001, cam_hd)))
        out[name] = {"chamfer_p95_mm": max(errors) * 1e3, "exact": exact}
    return out


def rvl_decode_ms(reps: int = 500) -> dict:
    """RVL decode of an HD720 Redwood frame alone, `reps` times: min (the machine's speed when no
    other job takes the core) and median (under this run's load), with the load beside them."""
    depth = redwood_frames(str(FIXTURES), *HD720)[0][0]
    stream = rvl.encode(depth)
    rvl.decode(stream, *HD720)
    load = os.getloadavg()[0]
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        rvl.decode(stream, *HD720)
        times.append((time.perf_counter() - t) * 1e3)
    t = time.perf_counter()
    for _ in range(10):
        rvl.encode(depth)
    return {"reps": reps, "decode_ms_min": float(np.min(times)), "decode_ms_median": float(np.median(times)),
            "decode_ms_p90": float(np.percentile(times, 90)), "load_average_1min": load,
            "encode_ms_mean": (time.perf_counter() - t) * 100, "bytes": len(stream), "ratio": depth.nbytes / len(stream)}


def machine_probe_ms(reps: int = 30) -> float:
    """A fixed piece of the server's work (RVL decode of the HD720 frame), median of `reps`, timed
    just before a case: how fast this shared machine ran then — cases that ran slower were slowed."""
    stream = rvl.encode(redwood_frames(str(FIXTURES), *HD720)[0][0])
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        rvl.decode(stream, *HD720)
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1e3)


def voxel_fill(voxel_m: float = 0.01, max_range_m: float = 2.5, n_poses: int = 10) -> dict:
    """Occupied 1 cm world voxels of the simulator's HD720 and 640x360 depth from the same ten poses
    (the maze's true geometry: no upscaling involved)."""
    from rf.frames import camera_mount, se2_to_se3
    from rf.sim.config import SimLinkConfig
    from rf.sim.world import SimWorld

    mount = camera_mount(0.08, 0.0, 0.16)
    rng = np.random.default_rng(0)
    poses = [(float(rng.uniform(-1.5, 1.5)), float(rng.uniform(-1.5, 1.5)), float(rng.uniform(-math.pi, math.pi)))
             for _ in range(n_poses)]
    voxels = {}
    for size in (HD720, DOWNSCALED):
        world = SimWorld(SimLinkConfig(camera={"width": size[0], "height": size[1], "max_depth_m": max_range_m}), mount)
        keys: list[np.ndarray] = []
        for pose in poses:
            frame = world.capture_frame_at(pose, 0.0)
            T = (se2_to_se3(*pose) @ mount).as_matrix()
            points = camera_points(frame.depth, 1.0, frame.camera, max_range_m)
            cells = np.floor((points @ T[:3, :3].T + T[:3, 3]) / voxel_m).astype(np.int64) + (1 << 20)
            keys.append((cells[:, 0] << 42) | (cells[:, 1] << 21) | cells[:, 2])  # ±10 km in 21 bits each
        voxels[size] = np.unique(np.concatenate(keys))
    hd, small = voxels[HD720], voxels[DOWNSCALED]
    return {"voxel_size_m": voxel_m, "max_range_m": max_range_m, "poses": n_poses,
            "hd720_voxels": len(hd), "640x360_voxels": len(small),
            "640x360_fills_of_hd720": len(np.intersect1d(hd, small, assume_unique=True)) / len(hd)}


def main() -> None:
    args = shaped_link.start(__doc__, REMOTE_IP, 20.0, "raw HD720 and the shipped config only (the test)", "uplink.json")
    cases = [c for c in CASES if not args.quick or c[0].startswith("raw") or c[3]]
    load_at_start = os.getloadavg()[0]
    errors = point_errors()
    results = []
    for name, codec, size, shipped in cases:
        load, probe_ms = os.getloadavg()[0], machine_probe_ms()
        r = one_case(name, codec, size, shipped, args.seconds)
        r.update(point_error=errors[name], load_average_1min=load, machine_probe_ms=probe_ms)
        r["fused_hz_over_raw_hd720"] = r["fused_hz"] / max(results[0]["fused_hz"], 1e-9) if results else 1.0
        results.append(r)
        print(f"  {name:38s} {r['uplink_mbps']:5.1f} Mbit/s  fused {r['fused_hz']:4.1f} Hz  age p50/p99 "
              f"{r['frame_age_p50_ms'] or float('nan'):6.0f}/{r['frame_age_p99_ms'] or float('nan'):6.0f} ms  throttle "
              f"{r['throttle_ms_at_end']:4d} ms  CPU {r['server_cpu_ms_per_frame']:5.1f} ms/frame  "
              f"Chamfer p95 {errors[name]['chamfer_p95_mm']:.2f} mm{' (exact)' if errors[name]['exact'] else ''}  "
              f"(load {load:.1f}, probe {probe_ms:.1f} ms)", flush=True)
    out = {
        "link": link_description(ONE_WAY_S),
        "robot": "tests/peers/rosbridge_server.py: Redwood frames 0/1 (640x480 cropped to 640x360, scaled), 30 Hz, "
                 "JPEG colour q80 at the depth's size, CBOR",
        "server": f"{CONFIG.relative_to(REPO)} link settings (back-pressure on), fusion 1 cm voxels, 2.5 m",
        "seconds_per_case": args.seconds,
        "machine": f"{os.cpu_count()} cores (shared, noisy); peer, proxy and server share them",
        "load_average_1min_at_start": load_at_start, "load_average_1min_at_end": os.getloadavg()[0],
        "cases": results,
        "rvl_hd720": rvl_decode_ms(),
        "voxel_fill": voxel_fill(),
        "voxel_fill_2cm": voxel_fill(voxel_m=0.02),
    }
    print(f"  RVL HD720 decode min {out['rvl_hd720']['decode_ms_min']:.2f} ms, median {out['rvl_hd720']['decode_ms_median']:.2f} ms "
          f"({out['rvl_hd720']['reps']} reps, load {out['rvl_hd720']['load_average_1min']:.1f}), 640x360 fills "
          f"{out['voxel_fill']['640x360_fills_of_hd720'] * 100:.1f} % of HD720's 1 cm voxels")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
