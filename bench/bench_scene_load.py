"""Benchmark: a 1,000,000-Gaussian SH-degree-3 INRIA PLY → viser-ready arrays.

Methods (each in its own subprocess, so that peak memory is its own):
  baseline — the common approach: `plyfile` reads the file, every named property is stacked
             into arrays with np.stack, quaternion → matrix built with np.stack, covariances by
             einsum (what most 3DGS viewer scripts do).
  fast     — `rf.scene.io.load_scene` (header → structured dtype, body read in 16 MiB blocks
             straight into float32 arrays) + `rf.scene.viser_arrays.to_viser` (vectorised
             float32 quaternion → rotation, the six entries of R S Sᵀ Rᵀ from contiguous (N,) arrays).
             All SH kept.
  fast_dc  — the same with `max_sh_degree=0`, all viser draws (view-independent colour).

Timing: median of REPS runs of each method, each in a fresh process (as a viewer loads a scene
once: the first touch of every new page is part of the cost), methods interleaved, with the file
in the page cache.
Memory: peak RSS increase of the process over its RSS just before the load (worst of the runs) (VmHWM − VmRSS
from /proc/self/status; VmHWM counts every page the process touched, numpy or not, and unlike
getrusage's ru_maxrss it does not inherit the parent's high-water mark across fork/exec).
Figures go to bench/results/scene_load.json. The machine is shared and noisy: ratios from the
same run are meaningful, absolute times less so.
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import subprocess
import sys
import tempfile

N = 1_000_000
SH_DEGREE = 3
REPS = 7
RESULTS = pathlib.Path(__file__).resolve().parent / "results" / "scene_load.json"

_CHILD = r"""
import json, sys, time
import numpy as np

SH_C0 = 0.28209479177387814


def baseline(path):
    import plyfile
    v = plyfile.PlyData.read(path)["vertex"]
    means = np.stack([v["x"], v["y"], v["z"]], axis=1)
    sh_dc = np.stack([v[f"f_dc_{i}"] for i in range(3)], axis=1)
    rest_names = sorted((p.name for p in v.properties if p.name.startswith("f_rest_")), key=lambda s: int(s[7:]))
    k = len(rest_names) // 3
    sh_rest = np.stack([v[name] for name in rest_names], axis=1).reshape(-1, 3, k).transpose(0, 2, 1)
    opacity = np.asarray(v["opacity"])
    scales = np.exp(np.stack([v[f"scale_{i}"] for i in range(3)], axis=1))
    q = np.stack([v[f"rot_{i}"] for i in range(4)], axis=1)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    R = np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1),
    ], axis=1)
    cov = np.einsum("nij,nj,nkj->nik", R, scales**2, R)
    rgbs = np.clip(0.5 + SH_C0 * sh_dc, 0, 1)
    opacities = 1 / (1 + np.exp(-opacity))[:, None]
    return means, cov, rgbs, opacities, sh_rest


def fast(path, degree):
    from rf.scene.io import load_scene
    from rf.scene.viser_arrays import to_viser
    scene = load_scene(path, max_sh_degree=degree)
    s = to_viser(scene)
    return s.centers, s.covariances, s.rgbs, s.opacities, scene.sh_rest


def status_kib(field):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(field + ":"):
                return int(line.split()[1])


method, path, reps = sys.argv[1], sys.argv[2], int(sys.argv[3])
run = {"baseline": baseline, "fast": lambda p: fast(p, 3), "fast_dc": lambda p: fast(p, 0)}[method]
import plyfile  # noqa: F401  (imports before the measurement, for every method alike)
import rf.scene.io, rf.scene.viser_arrays  # noqa: F401
before = status_kib("VmRSS")
times = []
for _ in range(reps):
    t0 = time.perf_counter()
    out = run(path)
    times.append(time.perf_counter() - t0)
    shapes = [list(a.shape) for a in out]
    dtypes = [str(a.dtype) for a in out]
    del out
peak = status_kib("VmHWM")
print(json.dumps({"times_s": times, "rss_before_kib": before, "peak_rss_kib": peak, "shapes": shapes, "dtypes": dtypes}))
"""


def _run_all(methods: tuple[str, ...], path: str) -> dict[str, dict]:
    """REPS fresh processes per method, one load each (a viewer loads once: first-touch page
    faults included), interleaved method by method so that load from other users of the
    machine falls on all methods alike."""
    repo = pathlib.Path(__file__).resolve().parent.parent
    env = dict(os.environ, PYTHONPATH=str(repo))
    runs: dict[str, list[dict]] = {m: [] for m in methods}
    for _ in range(REPS):
        for method in methods:
            proc = subprocess.run([sys.executable, "-c", _CHILD, method, path, "1"],
                                  capture_output=True, text=True, env=env, check=True)  # fmt: skip
            runs[method].append(json.loads(proc.stdout))
    return {
        method: {
            "times_s": [r["times_s"][0] for r in rs],
            "peak_increase_kib": [r["peak_rss_kib"] - r["rss_before_kib"] for r in rs],
            "shapes": rs[0]["shapes"],
            "dtypes": rs[0]["dtypes"],
        }
        for method, rs in runs.items()
    }


def main() -> None:
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent))
    import numpy as np

    from rf.scene.io import save_scene
    from rf.scene.synthetic import random_scene

    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.ply")
        save_scene(random_scene(N, SH_DEGREE, seed=0), path)
        file_bytes = os.path.getsize(path)
        with open(path, "rb") as f:  # warm the page cache for every method alike
            while f.read(1 << 24):
                pass
        results = _run_all(("baseline", "fast", "fast_dc"), path)

    report: dict = {
        "gaussians": N,
        "sh_degree": SH_DEGREE,
        "file_mib": round(file_bytes / 2**20, 1),
        "reps": REPS,
        "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores (shared, noisy)",
        "methods": {},
    }
    base_median = float(np.median(results["baseline"]["times_s"]))
    for method, r in results.items():
        median = float(np.median(r["times_s"]))
        peak_increase = max(r["peak_increase_kib"]) * 1024  # the worst of the runs
        report["methods"][method] = {
            "median_s": round(median, 4),
            "times_s": [round(t, 4) for t in r["times_s"]],
            "speedup_vs_baseline": round(base_median / median, 2),
            "peak_rss_increase_mib": round(peak_increase / 2**20, 1),
            "peak_rss_increase_over_file_size": round(peak_increase / file_bytes, 2),
            "output_shapes": r["shapes"],
            "output_dtypes": r["dtypes"],
        }
    report["target"] = "fast ≥ 3× baseline; peak RSS increase < 2× file size"
    fast = report["methods"]["fast"]
    report["target_met"] = fast["speedup_vs_baseline"] >= 3 and fast["peak_rss_increase_over_file_size"] < 2
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(report, indent=2) + "\n")
    print(f"{N} Gaussians, SH degree {SH_DEGREE}, file {report['file_mib']} MiB, median of {REPS}")
    for method, m in report["methods"].items():
        print(f"  {method:9s} {m['median_s']:.3f} s  ×{m['speedup_vs_baseline']:.2f} vs baseline  "
              f"peak RSS +{m['peak_rss_increase_mib']:.0f} MiB ({m['peak_rss_increase_over_file_size']:.2f}× file)")  # fmt: skip
    print(f"target met: {report['target_met']}  → {RESULTS}")


if __name__ == "__main__":
    main()
