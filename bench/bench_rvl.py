"""Benchmark: RVL decode of one HD720 depth frame (`rf/links/rvl.py`), the issue's ≤ 3 ms target.

The frame is a real one (Redwood, `../shared/fixtures`, scaled to 1280 x 720 as bench_uplink's test
peer sends it), RVL-encoded once; then `reps` rounds, each timing one RVL decode and, as the named
baseline in the same round, OpenCV's PNG decode of the same frame (the other compressedDepth
codec). Min is the machine's speed when no other job takes the core, median what this run's load
left of it; the load averages are recorded beside them. `--baseline-module` also times another
revision's decoder in the same rounds, e.g. the one before a change:

    git show main:rf/links/rvl.py > /tmp/rvl_main.py
    .venv/bin/python bench/bench_rvl.py --baseline-module /tmp/rvl_main.py
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import pathlib
import sys
import time

import cv2
import numpy as np

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path[:0] = [str(REPO), str(REPO / "tests")]

from peers.rosbridge_server import redwood_frames  # noqa: E402
from rf.links import rvl  # noqa: E402

HD720 = (1280, 720)
RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "rvl.json"
FIXTURES = pathlib.Path(os.environ.get("RF_FIXTURES", REPO.parent / "shared" / "fixtures"))
if not FIXTURES.is_dir():
    FIXTURES = pathlib.Path("/work/shared/fixtures")


def stats_ms(times_s: list[float]) -> dict:
    ms = np.asarray(times_s) * 1e3
    return {"min": round(float(ms.min()), 3), "median": round(float(np.median(ms)), 3), "p90": round(float(np.percentile(ms, 90)), 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=500)
    parser.add_argument("--baseline-module", type=pathlib.Path, help="another revision's rvl.py, timed in the same rounds")
    args = parser.parse_args()
    depth = redwood_frames(str(FIXTURES), *HD720)[0][0]
    stream = rvl.encode(depth)
    png = cv2.imencode(".png", depth)[1].tobytes()
    decoders = {"rvl": lambda: rvl.decode(stream, *HD720), "png_baseline": lambda: cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)}
    if args.baseline_module:
        spec = importlib.util.spec_from_file_location("rvl_baseline", args.baseline_module)
        other = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(other)
        decoders["rvl_baseline_module"] = lambda: other.decode(stream, *HD720)
    for name, decode in decoders.items():  # warm (numba) and check: every decoder gives the frame back
        if not np.array_equal(decode(), depth):
            raise SystemExit(f"{name} does not decode the frame exactly")
    load_before = os.getloadavg()
    times: dict = {name: [] for name in decoders}
    for _ in range(args.reps):
        for name, decode in decoders.items():
            t0 = time.perf_counter()
            decode()
            times[name].append(time.perf_counter() - t0)
    out = {
        "frame": f"Redwood depth frame 0 scaled to {HD720[0]}x{HD720[1]}, uint16 mm",
        "reps": args.reps, "rvl_bytes": len(stream), "png_bytes": len(png),
        "decode_ms": {name: stats_ms(t) for name, t in times.items()},
        "baseline_module": str(args.baseline_module) if args.baseline_module else None,
        "load_average_before": load_before, "load_average_after": os.getloadavg(), "cpus": os.cpu_count(),
    }  # fmt: skip
    out["rvl_median_over_png_median"] = round(out["decode_ms"]["rvl"]["median"] / out["decode_ms"]["png_baseline"]["median"], 3)
    for name, s in out["decode_ms"].items():
        print(f"{name:20s} min {s['min']:.2f}  median {s['median']:.2f}  p90 {s['p90']:.2f} ms")
    print(f"load average before {load_before}, after {out['load_average_after']}")
    RESULTS.write_text(json.dumps(out, indent=2))
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
