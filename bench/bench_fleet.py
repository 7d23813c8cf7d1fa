"""Several robots on one server: 1, 2 and 3 simulated robots at their full camera rate.

`rf serve` runs as its own process with the first N robots of configs/sim_fleet.yaml (each camera
640 x 360 at 15 Hz, fusion and the localiser on, the 3D view served but unwatched). One driver per
robot (this process, asyncio) holds that robot's lease over its own /api/v1/teleop?robot= socket
and streams joystick input at 30 Hz for `SECONDS`; its command RTT is the ack's round trip on its
own clock. Per robot: fused frames per second (the state's frames_fused over the window) and the
simulator's lag behind the wall clock; for the server: process CPU time / wall time (1.0 = one
core). The machine is shared: /proc/loadavg is printed and written beside each figure, and N
robots are compared with the 1-robot run of the same invocation. Writes bench/results/fleet.json.

    python bench/bench_fleet.py [--seconds 20] [--robots 1,2,3]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import pathlib
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np
import yaml

REPO = pathlib.Path(__file__).resolve().parent.parent
CONFIG = REPO / "configs" / "sim_fleet.yaml"
INPUT_HZ = 30.0
CAMERA_HZ = 15.0
TICK_S = os.sysconf("SC_CLK_TCK")


def loadavg() -> str:
    return pathlib.Path("/proc/loadavg").read_text().split(" ", 3)[:3].__str__()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_s(pid: int) -> float:
    """utime + stime of the process (all its threads), seconds."""
    fields = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK_S


def write_config(n: int, folder: pathlib.Path) -> pathlib.Path:
    data = yaml.safe_load(CONFIG.read_text())
    data["robots"] = data["robots"][:n]
    for robot in data["robots"]:
        robot["link"]["maze"] = str(REPO / "configs" / "maze.yaml")
    data["teleop"]["lease_timeout_s"] = 10.0
    path = folder / f"fleet{n}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def get_json(url: str) -> dict:
    import httpx

    return httpx.get(url, timeout=10).json()


async def drive(ws_url: str, robot: str, seconds: float) -> list[float]:
    """One operator on `robot`: lease, then joystick at INPUT_HZ (slow circles); the ack RTTs, ms."""
    import websockets

    rtts_ms: list[float] = []
    async with websockets.connect(f"{ws_url}?robot={robot}", max_size=None) as ws:
        await ws.send(json.dumps({"type": "acquire", "holder": f"bench-{robot}"}))
        while json.loads(await ws.recv())["type"] != "lease":
            pass

        async def reader() -> None:
            async for text in ws:
                m = json.loads(text)
                if m["type"] == "ack" and m["ok"]:
                    rtts_ms.append(time.perf_counter() * 1e3 - m["client_time_ms"])

        task = asyncio.create_task(reader())
        seq, end = 0, time.monotonic() + seconds
        next_s = time.monotonic()
        while time.monotonic() < end:
            seq += 1
            await ws.send(json.dumps({"type": "joy", "seq": seq, "client_time_ms": time.perf_counter() * 1e3,
                                      "linear": 0.3, "angular": 1.0, "deadman": True}))
            next_s += 1 / INPUT_HZ
            await asyncio.sleep(max(0.0, next_s - time.monotonic()))
        await ws.send(json.dumps({"type": "release"}))
        await asyncio.sleep(0.2)
        task.cancel()
    return rtts_ms


def run(n: int, seconds: float, folder: pathlib.Path) -> dict:
    port = free_port()
    config = write_config(n, folder)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    server = subprocess.Popen([sys.executable, "-m", "rf.cli", "serve", "--config", str(config), "--port", str(port)],
                              cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    base = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 300
        while True:
            try:
                robots = get_json(base + "/api/v1/robots")["robots"]
                if all(get_json(f"{base}/api/v1/robots/{r['name']}/state")["frames"]["frames_fused"] > 10 for r in robots):
                    break
            except Exception:
                pass
            if server.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the server with {n} robots did not start: {server.stderr.read()[-2000:]}")
            time.sleep(1.0)
        names = [r["name"] for r in robots]
        time.sleep(3.0)  # settle after start-up
        before = {name: get_json(f"{base}/api/v1/robots/{name}/state")["frames"]["frames_fused"] for name in names}
        cpu0, wall0, load0 = cpu_s(server.pid), time.monotonic(), loadavg()

        async def all_drivers():
            return await asyncio.gather(*(drive(f"ws://127.0.0.1:{port}/api/v1/teleop", name, seconds) for name in names))

        rtts = asyncio.run(all_drivers())
        cpu1, wall1 = cpu_s(server.pid), time.monotonic()
        states = {name: get_json(f"{base}/api/v1/robots/{name}/state") for name in names}
        robots_out = {}
        for name, rtt in zip(names, rtts):
            fused = states[name]["frames"]["frames_fused"] - before[name]
            robots_out[name] = {
                "fused_hz": round(fused / (wall1 - wall0), 2),
                "camera_hz": CAMERA_HZ,
                "sim_lag_s": states[name]["link_lag_s"],
                "rtt_p50_ms": round(float(np.percentile(rtt, 50)), 1) if rtt else None,
                "rtt_p99_ms": round(float(np.percentile(rtt, 99)), 1) if rtt else None,
                "acks": len(rtt),
            }
        return {"robots": n, "window_s": round(wall1 - wall0, 1), "server_cpu_cores": round((cpu1 - cpu0) / (wall1 - wall0), 2),
                "loadavg_start": load0, "loadavg_end": loadavg(), "per_robot": robots_out}
    finally:
        server.terminate()
        try:
            server.wait(timeout=20)
        except subprocess.TimeoutExpired:
            server.kill()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--robots", default="1,2,3")
    args = parser.parse_args()
    print(f"cores: {os.cpu_count()}  loadavg: {loadavg()}")
    results = []
    with tempfile.TemporaryDirectory() as folder:
        for n in (int(x) for x in args.robots.split(",")):
            r = run(n, args.seconds, pathlib.Path(folder))
            results.append(r)
            per = "  ".join(f"{name}: {v['fused_hz']} Hz fused, RTT p99 {v['rtt_p99_ms']} ms, lag {v['sim_lag_s']}"
                            for name, v in r["per_robot"].items())
            print(f"{n} robot(s): server CPU {r['server_cpu_cores']} cores  load {r['loadavg_start']}→{r['loadavg_end']}  {per}")
    base = results[0]
    for r in results[1:]:
        r["vs_first"] = {
            "cpu_ratio": round(r["server_cpu_cores"] / base["server_cpu_cores"], 2),
            "mean_fused_hz_ratio": round(np.mean([v["fused_hz"] for v in r["per_robot"].values()])
                                         / np.mean([v["fused_hz"] for v in base["per_robot"].values()]), 2),
        }
        print(f"{r['robots']} vs {base['robots']} robot(s): CPU ×{r['vs_first']['cpu_ratio']}, "
              f"fused Hz per robot ×{r['vs_first']['mean_fused_hz_ratio']}")
    out = REPO / "bench" / "results" / "fleet.json"
    out.write_text(json.dumps({"cores": os.cpu_count(), "config": "configs/sim_fleet.yaml", "input_hz": INPUT_HZ,
                               "runs": results}, indent=2) + "\n")
    print(f"wrote {out.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
