"""Recording overhead: command latency and fused frame rate with MCAP recording on vs off.

The simulator at HD720 / 30 Hz with fusion running (no viewer), in process; a driver thread feeds
joystick inputs to the arbiter at 60 Hz stamped on receipt (perf_counter), and the arbiter's
`sent` topic gives receipt → `link.send_velocity` per input. Runs alternate off / on (REPS each,
SECONDS each); the baseline is the recording-off run of the same process. With recording on, the
recorder's own counters give the bytes per channel (before compression) and the file its size
(zstd chunks): both as MB per minute. Writes bench/results/record.json.
"""

from __future__ import annotations

import json
import pathlib
import sys
import tempfile
import threading
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from rf.config import parse_config  # noqa: E402
from server.runtime import Runtime  # noqa: E402

SECONDS = 8.0
REPS = 2
INPUT_HZ = 60.0


def run(record: bool, out_dir: pathlib.Path) -> dict:
    config = parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "camera": {"width": 1280, "height": 720, "rate_hz": 30.0}},
        "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
        "scene": {"enabled": False},
        "record": {"dir": str(out_dir)},
    }, REPO / "configs")
    runtime = Runtime(config, with_viewer=False)
    latencies_ms: list[float] = []
    runtime.arbiter.sent.subscribe(
        lambda s: latencies_ms.append((s.sent_s - s.source.received_s) * 1e3)
        if s.source is not None and s.source.received_s is not None and s.reason == "drive" else None
    )
    runtime.start()
    stop = threading.Event()
    lease = runtime.arbiter.acquire_lease("bench")

    def drive() -> None:
        seq = 0
        while not stop.is_set():
            seq += 1
            runtime.arbiter.set_joystick(lease.lease_id, 0.3 * np.sin(seq / 60), 0.5, True, seq=seq,
                                         received_s=time.perf_counter())
            stop.wait(1.0 / INPUT_HZ)

    time.sleep(1.0)  # JIT warm-up of the first frames
    path = runtime.recording.start(f"bench-{time.time_ns()}") if record else None
    fused0, t0 = runtime.fusion.stats.fused, time.perf_counter()
    latencies_ms.clear()
    driver = threading.Thread(target=drive, daemon=True)
    driver.start()
    time.sleep(SECONDS)
    stop.set()
    driver.join()
    elapsed_s = time.perf_counter() - t0
    fused = runtime.fusion.stats.fused - fused0
    stats = runtime.recording.stop() if record else None
    runtime.close()
    result = {
        "command_latency_ms_p50": float(np.percentile(latencies_ms, 50)),
        "command_latency_ms_p99": float(np.percentile(latencies_ms, 99)),
        "commands": len(latencies_ms),
        "fused_hz": fused / elapsed_s,
    }
    if stats is not None:
        minutes = stats["duration_s"] / 60.0
        result["recording"] = {
            "duration_s": stats["duration_s"],
            "file_mb_per_min": path.stat().st_size / 1e6 / minutes,
            "uncompressed_mb_per_min_by_channel": {k: v / 1e6 / minutes for k, v in sorted(stats["bytes"].items())},
            # Per message, so other rates extrapolate (a loaded machine delivers fewer than 30 frames/s).
            "kb_per_message_by_channel": {k: v / 1e3 / stats["written"][k] for k, v in sorted(stats["bytes"].items())},
            "dropped_by_channel": stats["dropped"],
            "written_by_channel": stats["written"],
        }
        path.unlink()
    return result


def main() -> None:
    out_dir = pathlib.Path(tempfile.mkdtemp(prefix="bench-record-"))
    runs = {"off": [], "on": []}
    for _ in range(REPS):
        for mode in ("off", "on"):
            runs[mode].append(run(mode == "on", out_dir))
            print(mode, json.dumps({k: v for k, v in runs[mode][-1].items() if k != "recording"}))

    def median(mode: str, key: str) -> float:
        return float(np.median([r[key] for r in runs[mode]]))

    summary = {
        "baseline": "the same process with recording off, runs alternating off/on",
        "camera": "1280x720 @ 30 Hz (sim), fusion on, no viewer",
        "seconds_per_run": SECONDS, "reps": REPS, "input_hz": INPUT_HZ,
        "machine": "2-core shared dev box (noisy: other engineers' jobs run beside it)",
        "command_latency_p99_ms": {"off": median("off", "command_latency_ms_p99"), "on": median("on", "command_latency_ms_p99")},
        "fused_hz": {"off": median("off", "fused_hz"), "on": median("on", "fused_hz")},
        "ratio_on_over_off": {
            "command_latency_p99": median("on", "command_latency_ms_p99") / median("off", "command_latency_ms_p99"),
            "fused_hz": median("on", "fused_hz") / median("off", "fused_hz"),
        },
        "recording": runs["on"][-1]["recording"],
        "runs": runs,
    }
    out = REPO / "bench" / "results" / "record.json"
    out.write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps({k: summary[k] for k in ("command_latency_p99_ms", "fused_hz", "ratio_on_over_off")}, indent=2))
    rec = summary["recording"]
    print(f"file: {rec['file_mb_per_min']:.1f} MB/min; by channel (uncompressed MB/min, kB/message):")
    for k, v in rec["uncompressed_mb_per_min_by_channel"].items():
        print(f"  {k:<22} {v:8.2f} {rec['kb_per_message_by_channel'][k]:9.2f}")
    print("dropped:", rec["dropped_by_channel"])


if __name__ == "__main__":
    main()
