"""A remote operator: the live view and driving over a 20 Mbit/s link with a 50 ms round trip.

Runs in a private user + network namespace (`unshare -rn`, re-executed automatically), so the
shaping touches nothing else. There, on the loopback: the server with the default config
(configs/sim_maze.yaml), a delaying TCP proxy in front of it (tests/peers/delay_proxy.py:
25 ms each way; the kernel has no `netem`), and `tc` (htb) limiting the proxy's traffic to
20 Mbit/s each way with a 100-packet queue (MTU 1500). Through the proxy, at once:

- a 3D view (tests/peers/viser_viewer.py: viser's protocol over /viewer/ws): when the scene's
  preview and the whole scene arrive after connecting, live clouds a second, their age (capture → arrival), bytes a second;
- a console's teleop socket: joystick messages at 30 Hz, the command round trip from their acks.

The far end has its own address (REMOTE_IP on the namespace's loopback): the server sees a remote
browser, not one on its own loopback (which has no ceiling). Links: "shaped" (the above),
"remote" (the same address, no delay, no shaping) and "loopback" (127.0.0.1 straight to the
server). Cases: the 200k-Gaussian maze on each, and before per-viewer budgets ("remote" with
viewer.max_mbps 10 000: every point of every frame to every viewer); a 727k maze (the paper's
room size) shaped. Packet loss is not emulated (a user-space proxy cannot drop TCP segments).

    python bench/bench_remote_link.py [--seconds 30] [--quick]   → bench/results/remote_link.json
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import os
import threading
import time

import numpy as np
import websockets

import shaped_link
from shaped_link import REPO, link_description, pct, shape_loopback, unshape_loopback

from peers import viser_viewer  # noqa: E402
from peers.delay_proxy import DelayProxy  # noqa: E402
from rf.config import load_config  # noqa: E402
from server.auth import AuthPolicy  # noqa: E402
from server.runtime import Runtime  # noqa: E402
from server.threaded import ThreadedServer, free_port  # noqa: E402

REMOTE_IP = "10.200.0.1"
ONE_WAY_S = 0.025
CONFIG = REPO / "configs" / "sim_maze.yaml"


async def drive(url: str, seconds: float) -> list[tuple[float, float]]:
    """A console's teleop socket: take the lease, send joystick messages at 30 Hz, time the acks:
    (time.monotonic() sent, round trip ms) of each."""
    rtts: list[tuple[float, float]] = []
    async with websockets.connect(url, ping_interval=None) as ws:  # as a browser: no pings of its own
        await ws.send(json.dumps({"type": "acquire", "holder": "remote-bench"}))
        sent: dict[int, float] = {}
        end = time.monotonic() + seconds

        async def reader() -> None:
            async for raw in ws:
                m = json.loads(raw)
                if m.get("type") == "ack" and m.get("seq") in sent:
                    t = sent.pop(m["seq"])
                    rtts.append((t, (time.monotonic() - t) * 1e3))

        task = asyncio.create_task(reader())
        seq = 0
        while time.monotonic() < end:
            sent[seq] = time.monotonic()
            await ws.send(json.dumps({"type": "joy", "seq": seq, "client_time_ms": time.monotonic() * 1e3,
                                      "linear": 0.0, "angular": 0.6, "deadman": True}))  # turn in place
            seq += 1
            await asyncio.sleep(1 / 30)
        await ws.send(json.dumps({"type": "stop"}))
        task.cancel()
    return rtts


def far_end(link: str, server_port: int, target: int, seconds: float, results) -> None:
    """The operator's side, in its own process (as a browser is: not under the server's GIL): the
    delaying proxy (unless `link` is loopback), the 3D view and the teleop socket. Puts
    ([(Received, s since start)], [(s since start, rtt ms)]) on `results`."""
    async def run() -> tuple[list, list]:
        proxy = None
        host = "127.0.0.1"
        if link != "loopback":
            host = REMOTE_IP
            proxy = DelayProxy(REMOTE_IP, target, server_port, ONE_WAY_S if link == "shaped" else 0.0)
            await proxy.start()
        t0 = time.monotonic()
        frames, teleop = await asyncio.gather(
            viser_viewer.watch(f"ws://{host}:{target}/viewer/ws", seconds),
            drive(f"ws://{host}:{target}/api/v1/teleop", seconds),
        )
        if proxy is not None:
            await proxy.close()
        return [(f, f.t_s - t0) for f in frames], [(t - t0, rtt) for t, rtt in teleop]

    results.put(asyncio.run(run()))


def one_case(n_gaussians: int, link: str, viewer: dict, seconds: float) -> dict:
    overrides = {"server": {"viser_port": free_port()}, "scene": {"maze": {"n_gaussians": n_gaussians}}, "viewer": viewer}
    runtime = Runtime(load_config(CONFIG, overrides))
    served = ThreadedServer(runtime, AuthPolicy(None, loopback=True))
    sent = []  # CloudSent (stamp_s, n_points) of every cloud handed to viser
    runtime.viewer.cloud_sent.subscribe(sent.append)
    port = int(served.url.rsplit(":", 1)[1])
    target = port if link == "loopback" else free_port()
    if link == "shaped":
        shape_loopback(target)
    results = multiprocessing.get_context("spawn").Queue()
    far = multiprocessing.get_context("spawn").Process(target=far_end, args=(link, port, target, seconds, results))
    try:
        far.start()
        frames, teleop = results.get(timeout=seconds + 60)
        far.join(timeout=10)
    finally:
        served.close()
        if link == "shaped":
            unshape_loopback()
    view = view_figures(frames, sent, seconds)
    loaded_s = view["full_scene_s"]
    steady = [rtt for t, rtt in teleop if loaded_s is not None and t > loaded_s + 1.0]
    every = [rtt for _, rtt in teleop]
    return {"gaussians": n_gaussians, "link": link, "max_mbps": runtime.config.viewer.max_mbps,
            "scene_preview_gaussians": runtime.config.viewer.scene_preview_gaussians, **view,
            "rtt_p50_ms": pct(steady, 50), "rtt_p99_ms": pct(steady, 99),
            "rtt_p99_ms_while_scene_loads": pct([rtt for t, rtt in teleop if t <= (loaded_s or 0) + 1.0], 99),
            "rtt_p99_ms_whole_run": pct(every, 99), "acks": len(every),
            "rtt_worst_ms": [(round(t, 2), round(rtt, 1)) for t, rtt in sorted(teleop, key=lambda e: -e[1])[:8]]}


def view_figures(frames: list, sent: list, seconds: float) -> dict:
    scenes = [(f, t) for f, t in frames if any(k.startswith("GaussianSplatsMessage") for k in f.kinds)]
    scene_s = scenes[0][1] if scenes else None  # the preview, or the whole scene when there is none
    full_s = scenes[-1][1] if scenes else None
    after = [(f, t) for f, t in frames if full_s is not None and t > full_s + 1.0]  # steady state
    window_s = max(1e-6, seconds - (full_s or seconds) - 1.0)
    clouds = [(f, t) for f, t in after if "PointCloudMessage:/live" in f.kinds]
    # A cloud's age: from its capture (the stamp of the newest cloud handed to viser before it
    # arrived) to its arrival. Arrivals are time.monotonic(), hand-overs perf_counter(), stamps time.time().
    to_perf, to_wall = time.perf_counter() - time.monotonic(), time.time() - time.monotonic()
    handed = np.array([c.handed_s for c in sent])
    ages_ms = []
    for f, _ in clouds:
        i = int(np.searchsorted(handed, f.t_s + to_perf, side="right")) - 1
        if i >= 0:
            ages_ms.append((f.t_s + to_wall - sent[i].stamp_s) * 1e3)
    points = [c.n_points for c in sent[-max(1, len(clouds)):]]
    return {
        "first_scene_s": scene_s,
        "full_scene_s": full_s,
        "scene_messages_bytes": [f.nbytes for f, _ in scenes],
        "cloud_hz": len(clouds) / window_s,
        "view_mbps": sum(f.nbytes for f, _ in after) * 8 / 1e6 / window_s,
        "bytes_per_s_per_viewer": sum(f.nbytes for f, _ in after) / window_s,
        "cloud_age_p50_ms": pct(ages_ms, 50), "cloud_age_p99_ms": pct(ages_ms, 99),
        "points_per_frame_mean": float(np.mean(points)) if points else None,
    }


def main() -> None:
    args = shaped_link.start(__doc__, REMOTE_IP, 30.0, "the 200k maze on the shaped link only (the test)", "remote_link.json")
    no_budget, no_preview = {"max_mbps": 10_000.0}, {"scene_preview_gaussians": 0}  # the behaviour before
    cases = [(200_000, "shaped", {})] if args.quick else [
        (200_000, "loopback", {}), (200_000, "remote", no_budget), (200_000, "remote", {}),
        (200_000, "shaped", {}), (727_019, "shaped", no_preview), (727_019, "shaped", {}),
    ]
    load_at_start = os.getloadavg()[0]
    results = []
    for n, link, viewer in cases:
        r = one_case(n, link, viewer, args.seconds)
        results.append(r)
        print(f"  {n:>7} Gaussians {link:8s} max {r['max_mbps']:>7.0f} Mbit/s preview {r['scene_preview_gaussians']:>6}: "
              f"scene {r['first_scene_s']:.1f} s (whole {r['full_scene_s']:.1f} s), {r['cloud_hz']:.1f} Hz, {r['view_mbps']:.1f} Mbit/s, "
              f"age p50 {r['cloud_age_p50_ms']:.0f} ms, RTT p50/p99 {r['rtt_p50_ms']:.0f}/{r['rtt_p99_ms']:.0f} ms "
              f"(p99 {r['rtt_p99_ms_while_scene_loads']:.0f} ms while the scene loads)")
    out = {
        "link": link_description(ONE_WAY_S),
        "config": "configs/sim_maze.yaml (sim camera 1280x720 @ 30 Hz); scene size per case",
        "seconds_per_case": args.seconds,
        "machine": f"{os.cpu_count()} cores (shared, noisy); the simulator's rendering competes for them",
        "load_average_1min_at_start": load_at_start, "load_average_1min_at_end": os.getloadavg()[0],
        "cases": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
