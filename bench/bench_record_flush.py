"""Data at risk in a real `rf serve` sim recording on a loaded machine: how long the file goes
without growing, and what a SIGKILL at each moment would lose.

`rf serve --record DIR` (the shipped sim maze: HD720 at 30 Hz, fusion, localiser, viewer) runs
beside `--busy N` Python busy loops (default 2 × the cores). A poller in this process watches the
file's size every 10 ms: a size change is a flush reaching the OS, i.e. what survives kill -9.
After a clean stop the file's chunk index says which log times each size covered, so for every
moment just before a growth, `at risk = now - newest log_time already in the file`: what a kill
then would lose (the writer's lag included, not only the flush interval). Also the recorder's own
`/recorder/stats` flush intervals. Run it against any checkout (`--code DIR`) to compare builds
in the same load. Writes bench/results/record_flush.json (or `--out`).
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import signal
import socket
import subprocess
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from mcap.reader import SeekingReader  # noqa: E402


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(code: pathlib.Path, seconds: float, busy: int) -> dict:
    out_dir = pathlib.Path(tempfile.mkdtemp(prefix="rf-flush-"))
    loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(busy)]
    server = subprocess.Popen(
        [sys.executable, "-m", "rf.cli", "serve", "--port", str(free_port()), "--record", str(out_dir),
         "--log-level", "WARNING"],
        cwd=code, env={**os.environ, "PYTHONPATH": str(code)}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 240.0
        while not list(out_dir.glob("*.mcap")):
            if server.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"rf serve did not start recording: {server.stderr.read().decode()[-2000:]}")
            time.sleep(0.1)
        path = next(out_dir.glob("*.mcap"))
        time.sleep(3.0)  # past the start-up (JIT compiles, first frames)
        samples: list[tuple[float, int]] = []  # (wall s, file size)
        load = [os.getloadavg()[0]]
        end = time.monotonic() + seconds
        size = -1
        while time.monotonic() < end:
            now_size = path.stat().st_size
            if now_size != size:
                samples.append((time.time(), now_size))
                size = now_size
            else:
                samples.append((time.time(), size))
            time.sleep(0.01)
        load.append(os.getloadavg()[0])
    finally:
        server.send_signal(signal.SIGINT)
        try:
            server.wait(timeout=60)
        except subprocess.TimeoutExpired:
            server.kill()
        for loop in loops:
            loop.kill()
    with open(path, "rb") as f:
        reader = SeekingReader(f)
        summary = reader.get_summary()
        chunks = sorted((c.chunk_start_offset + c.chunk_length, c.message_end_time * 1e-9) for c in summary.chunk_indexes)
        window = (samples[0][0] * 1e9, samples[-1][0] * 1e9)  # the recorder's own figures over the same span
        stats = [m for t, _, m in _json_messages(reader, "/recorder/stats") if window[0] <= t <= window[1]]
    ends = np.array([e for e, _ in chunks])
    newest = np.maximum.accumulate(np.array([t for _, t in chunks]))

    def newest_log_s(size: int) -> float:
        i = np.searchsorted(ends, size, side="right")  # chunks wholly inside `size` bytes
        return newest[i - 1] if i > 0 else np.nan

    at_risk = np.array([t - newest_log_s(s) for t, s in samples])
    at_risk = at_risk[np.isfinite(at_risk)]
    grow_t = np.array([t for (t, s), (_, s0) in zip(samples[1:], samples[:-1]) if s != s0])
    gaps = np.diff(grow_t)
    # Every interval where the build reports them all, else the last one each second.
    recorder_intervals = [x for m in stats for x in m.get("flush_intervals_s", [])] or [
        m["last_flush_interval_s"] for m in stats if m.get("last_flush_interval_s") is not None]
    recorder_at_risk = [x for m in stats for x in m.get("at_risk_s", [])]
    dropped = stats[-1]["dropped"] if stats else {}
    written = stats[-1]["written"] if stats else {}
    return {
        "code": str(code), "seconds": seconds, "busy_loops": busy, "loadavg_1min": load,
        "file_growth_gap_s": {"median": float(np.median(gaps)), "p99": float(np.percentile(gaps, 99)),
                              "max": float(gaps.max()), "n": int(len(gaps))},
        "at_risk_s": {"median": float(np.median(at_risk)), "p99": float(np.percentile(at_risk, 99)),
                      "max": float(at_risk.max())},
        "recorder_flush_interval_s": {"median": float(np.median(recorder_intervals)) if recorder_intervals else None,
                                      "max": float(max(recorder_intervals)) if recorder_intervals else None},
        "recorder_at_risk_s": {"median": float(np.median(recorder_at_risk)) if recorder_at_risk else None,
                               "max": max(recorder_at_risk, default=None)},
        "recorder_max_frame_at_risk_s": stats[-1].get("max_frame_at_risk_s") if stats else None,  # (whole file)
        "written": written, "dropped": dropped,
    }


def _json_messages(reader, topic):
    for schema, channel, message in reader.iter_messages(topics=[topic]):
        yield message.log_time, channel, json.loads(message.data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--code", type=pathlib.Path, action="append", help="checkout(s) to run (default: this one)")
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--busy", type=int, default=2 * (os.cpu_count() or 1))
    parser.add_argument("--out", type=pathlib.Path, default=REPO / "bench" / "results" / "record_flush.json")
    args = parser.parse_args()
    results = []
    for code in args.code or [REPO]:
        result = run(code.resolve(), args.seconds, args.busy)
        print(json.dumps(result, indent=1), flush=True)
        results.append(result)
    args.out.parent.mkdir(exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
