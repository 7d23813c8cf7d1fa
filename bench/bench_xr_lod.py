"""Benchmark: a facility-size scene on the WebXR page, with Spark's LoD and splat budget against the
named baseline, the same scene drawn whole (LoD off: `xr.lod_above_gaussians` above its count).

A synthetic 3M-Gaussian facility (SH 0, ~1 cm Gaussians spread over 30 m × 30 m × 3 m) is served by
a real server; Debian's Chromium with IWER's emulated Quest 3 loads /xr/. Software WebGL is no GPU:
these are CPU-side figures (JavaScript, Spark's worker, SwiftShader), not headset frame rates.
For each case: time to first frame (navigation → the first frame drawn with the splats), JavaScript
ms per frame (the page's animation loop through `render`, median and p90 over the sampled frames),
and splats drawn per frame, on the flat page (desktop budget) and inside immersive-vr (headset
budget, foveated).

    .venv/bin/python bench/bench_xr_lod.py [--gaussians 3000000] [--seconds 8]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import platform
import statistics
import sys
import tempfile
import time

import numpy as np

REPO = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO / "tests"))
from test_console_browser import CHROMIUM, CHROMIUM_ARGS, light_browser_config  # noqa: E402
from test_xr_browser import INSTALL_IWER, IWER_BUNDLE  # noqa: E402

from rf.config import parse_config  # noqa: E402
from rf.scene.io import save_scene  # noqa: E402
from rf.scene.synthetic import random_scene  # noqa: E402
from server.auth import AuthPolicy  # noqa: E402
from server.runtime import Runtime  # noqa: E402
from server.threaded import ThreadedServer  # noqa: E402

RESULTS = REPO / "bench" / "results" / "xr_lod.json"


def facility(count: int) -> object:
    scene = random_scene(count, sh_degree=0, seed=1)
    rng = np.random.default_rng(2)
    scene.means[:] = np.column_stack([rng.uniform(-15, 15, count), rng.uniform(-15, 15, count),
                                      rng.uniform(0, 3, count)]).astype(np.float32)
    return scene


def sample(page, seconds: float) -> dict:
    """Frames over `seconds`: JS ms per frame and splats drawn (as Spark reports them)."""
    drawn: list[int] = []
    frames0 = page.evaluate("() => window.rfxr.frames")
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        drawn.append(page.evaluate("() => window.rfxr.splatsDrawn()"))
        time.sleep(0.25)
    frame_ms = page.evaluate("() => window.rfxr.frameMs.slice()")
    frames = page.evaluate("() => window.rfxr.frames") - frames0
    tail = frame_ms[-max(1, min(len(frame_ms), frames)):]
    return {
        "frames": frames, "fps": round(frames / seconds, 2),
        "js_ms_per_frame_median": round(statistics.median(tail), 1),
        "js_ms_per_frame_p90": round(float(np.percentile(tail, 90)), 1),
        "splats_drawn_median": int(statistics.median(drawn)), "splats_drawn_max": int(max(drawn)),
    }


def run_case(browser, scene_path: pathlib.Path, lod: bool, seconds: float) -> dict:
    base = light_browser_config().model_dump(mode="json")
    base["scene"] = {"path": str(scene_path)}
    base["xr"] = {"lod_above_gaussians": 1_000_000 if lod else 1_000_000_000}
    base["link"]["camera"]["enabled"] = False
    base["localise"] = {"enabled": False}  # its map of a 3M scene is not what is measured here
    config = parse_config(base, REPO / "configs")
    server = ThreadedServer(Runtime(config, with_viewer=False), AuthPolicy(None, loopback=True), start_timeout_s=900)
    try:
        server.http.get("/api/v1/scene.spz", timeout=600)  # encoded once per server, before the clock starts
        page = browser.new_page(viewport={"width": 640, "height": 400})
        page.add_init_script(path=str(IWER_BUNDLE))
        page.add_init_script(INSTALL_IWER)
        start = time.monotonic()
        page.goto(server.url + "/xr/")
        page.wait_for_function("() => window.rfxr && window.rfxr.scene.status !== 'loading'", timeout=900_000, polling=200)
        assert page.evaluate("() => window.rfxr.scene.status") == "loaded", page.evaluate("() => window.rfxr.scene")
        frames = page.evaluate("() => window.rfxr.frames")
        page.wait_for_function(f"() => window.rfxr.frames > {frames} && window.rfxr.splatsDrawn() > 0",
                               timeout=900_000, polling=100)
        first_frame_s = time.monotonic() - start
        flat = sample(page, seconds)
        print(json.dumps({"lod": lod, "time_to_first_frame_s": round(first_frame_s, 1), "flat": flat}), flush=True)
        # A frame can take seconds here: the click's own wait for the page would time out.
        page.locator("#enter-vr").click(no_wait_after=True, timeout=600_000)
        page.wait_for_function("() => window.rfxr.session", timeout=600_000, polling=500)
        time.sleep(2.0)  # Spark's LoD follows the head after a traversal or two
        vr = sample(page, seconds)
        page.close()
        return {"lod": lod, "time_to_first_frame_s": round(first_frame_s, 1), "flat": flat, "vr": vr}
    finally:
        server.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--gaussians", type=int, default=3_000_000)
    parser.add_argument("--seconds", type=float, default=8.0)
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    budgets = parse_config({"link": {"type": "sim", "maze": "maze.yaml"}}, REPO / "configs").xr
    result = {
        "gaussians": args.gaussians, "budget_flat": budgets.splat_budget_flat, "budget_vr": budgets.splat_budget_vr,
        "machine": f"{platform.machine()}, {platform.processor() or 'cpu'}; Chromium SwiftShader (no GPU)",
        "baseline": "the same scene with LoD off (drawn whole)", "cases": [],
    }
    RESULTS.parent.mkdir(exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "facility.ply"
        t = time.monotonic()
        save_scene(facility(args.gaussians), path)
        print(f"synthetic facility: {args.gaussians:,} Gaussians written in {time.monotonic() - t:.1f} s", flush=True)
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            for lod in (True, False):
                case = run_case(browser, path, lod, args.seconds)
                print(json.dumps(case), flush=True)
                result["cases"].append(case)
                RESULTS.write_text(json.dumps(result, indent=2) + "\n")  # each case as it is measured
            browser.close()
    print(f"wrote {RESULTS}")

if __name__ == "__main__":
    main()
