"""Command latency: joystick websocket message in → arbiter target → command handed to the link.

A real uvicorn server with the simulator; one driver streams joystick messages at 60 Hz over
/api/v1/teleop while 5 extra console clients watch the telemetry stream on the same endpoint.
Measured on the server's clock (perf_counter):
  receipt → target: the websocket handler got the message → the arbiter made it its target;
  receipt → send:   … → the next `link.send_velocity` after that (the arbiter forwards a fresh
                    input at once, at most `max_output_hz`, so this is its thread's wake-up);
and on the driver's clock the ack round trip. Two runs: the sim camera off (teleop path alone)
and on at its default rate with fusion running (the loaded case). Median of 3 repetitions each.
Writes bench/results/teleop.json.
"""

from __future__ import annotations

import asyncio
import json
import os
import pathlib
import sys
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from rf.config import load_config  # noqa: E402
from server.auth import AuthPolicy  # noqa: E402
from server.runtime import Runtime  # noqa: E402
from server.threaded import ThreadedServer as Served  # noqa: E402

INPUT_HZ = 60.0
SECONDS = 6.0
VIEWERS = 5
REPS = 3


async def session(ws_url: str) -> list[float]:
    import websockets

    stop = asyncio.Event()

    async def viewer() -> None:
        async with websockets.connect(ws_url) as ws:
            while not stop.is_set():
                try:
                    await asyncio.wait_for(ws.recv(), 0.5)
                except asyncio.TimeoutError:
                    pass

    viewers = [asyncio.create_task(viewer()) for _ in range(VIEWERS)]
    rtts_ms: list[float] = []
    async with websockets.connect(ws_url) as ws:
        async def reader() -> None:
            async for text in ws:
                m = json.loads(text)
                if m["type"] == "ack" and m["ok"]:
                    rtts_ms.append(time.perf_counter() * 1e3 - m["client_time_ms"])

        read_task = asyncio.create_task(reader())
        await ws.send(json.dumps({"type": "acquire", "holder": "bench"}))
        await asyncio.sleep(0.3)
        period_s = 1.0 / INPUT_HZ
        next_s = time.perf_counter()
        for seq in range(int(SECONDS * INPUT_HZ)):
            axis = 0.6 + 0.4 * np.sin(seq / 20.0)  # keep the target changing
            await ws.send(json.dumps({"type": "joy", "seq": seq, "client_time_ms": time.perf_counter() * 1e3,
                                      "linear": float(axis), "angular": 0.0, "deadman": True}))
            next_s += period_s
            await asyncio.sleep(max(0.0, next_s - time.perf_counter()))
        await ws.send(json.dumps({"type": "release"}))
        await asyncio.sleep(0.2)
        read_task.cancel()
    stop.set()
    await asyncio.gather(*viewers)
    return rtts_ms


def one_run(camera: bool) -> dict:
    config = load_config(REPO / "configs" / "sim_maze.yaml", {
        "link": {"camera": {"enabled": camera}}, "scene": {"enabled": False},
    })
    runtime = Runtime(config, with_viewer=False)
    sent = []
    served = Served(runtime, AuthPolicy(None, loopback=True))
    targets = []
    unsubscribe = [runtime.arbiter.sent.subscribe(sent.append), runtime.arbiter.targets.subscribe(targets.append)]
    try:
        rtts_ms = asyncio.run(session(served.ws_url))
    finally:
        for u in unsubscribe:
            u()
        served.close()
    drive = [s for s in sent if s.source is not None and s.source.seq is not None]
    sends_s = np.array([s.sent_s for s in sent])  # (S,) every output, zero or not
    inputs = {s.source.seq: s.source for s in drive}
    # Inputs overwritten before a tick never reach the link themselves; each input's "next send"
    # is the first output after it became the target (carrying it or a newer input).
    taken = []
    to_send = []
    for src in targets:
        if src.received_s is None:
            continue
        taken.append(src.taken_s - src.received_s)
        i = np.searchsorted(sends_s, src.taken_s)
        if i < len(sends_s):
            to_send.append(sends_s[i] - src.received_s)
    return {
        "receipt_to_target_ms": _pct(np.array(taken) * 1e3),
        "receipt_to_send_ms": _pct(np.array(to_send) * 1e3),
        "ack_rtt_ms": _pct(np.array(rtts_ms)),
        "inputs_taken": len(targets),
        "inputs_seen_at_link": len(inputs),
        "acks": len(rtts_ms),
        "output_rate_hz": float((len(sends_s) - 1) / (sends_s[-1] - sends_s[0])) if len(sends_s) > 1 else None,
    }


def _pct(values: np.ndarray) -> dict:
    if values.size == 0:
        return {"n": 0}
    return {"n": int(values.size), "p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
            "max": float(values.max())}


def median_of(runs: list[dict], key: str, stat: str) -> float:
    return float(np.median([r[key][stat] for r in runs]))


def main() -> None:
    results = {"input_hz": INPUT_HZ, "seconds_per_rep": SECONDS, "extra_viewers": VIEWERS, "reps": REPS,
               "machine": f"{os.cpu_count()} cores (shared, noisy)",
               "load_average_1min_at_start": os.getloadavg()[0]}
    for name, camera in (("teleop_only", False), ("with_sim_camera_and_fusion", True)):
        runs = [one_run(camera) for _ in range(REPS)]
        summary = {f"{k}_{s}": median_of(runs, k, s) for k in ("receipt_to_target_ms", "receipt_to_send_ms",
                                                                "ack_rtt_ms") for s in ("p50", "p99")}
        summary["output_rate_hz"] = float(np.median([r["output_rate_hz"] for r in runs]))
        results[name] = {"median_of_reps": summary, "reps": runs}
        print(f"{name}:")
        for k, v in summary.items():
            print(f"  {k:28s} {v:8.3f}")
    base = results["teleop_only"]["median_of_reps"]
    loaded = results["with_sim_camera_and_fusion"]["median_of_reps"]
    results["load_average_1min_at_end"] = os.getloadavg()[0]
    results["loaded_over_idle_receipt_to_target_p99"] = loaded["receipt_to_target_ms_p99"] / base["receipt_to_target_ms_p99"]
    results["target_p99_lt_5ms_met"] = {
        "receipt_to_target": base["receipt_to_target_ms_p99"] < 5.0,
        "receipt_to_send": base["receipt_to_send_ms_p99"] < 5.0,
    }
    out = REPO / "bench" / "results" / "teleop.json"
    out.write_text(json.dumps(results, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
