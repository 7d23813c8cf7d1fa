"""Shown-pose error during study trials on a loaded machine: the scripted participant of
tests/test_study.py (REST only), one participant's three conditions, beside `--busy N` Python
busy loops (default 2 × the cores).

Each poll of `/api/v1/state` gives the shown pose and the simulator's truth; its error is the
distance between them. Beside it: how much simulated time passed while the state was built (the
link's clock read in this process just before and just after the request): a pose and a truth
read at different moments differ by about speed × that time, which is no localisation error.
Where the state gives `pose_stamp_s` (the link-clock time both are for) that is printed too. Run
it against any checkout (`--code DIR`, in a subprocess each) to compare builds under the same load.
Writes bench/results/study_pose_load.json (or `--out`).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import subprocess
import sys
import tempfile
import threading
import time

REPO = pathlib.Path(__file__).resolve().parent.parent
CAP_LINEAR, CAP_ANGULAR = 0.2, 1.5
STUDY_SIM = {  # tests/test_study.py's: drifting odometry, so the localiser's correction grows in every trial
    "link": {"type": "sim", "maze": "maze.yaml", "speed_factor": 2.0,
             "camera": {"width": 320, "height": 180, "rate_hz": 10},
             "odometry": {"linear_scale_error": 0.04, "angular_scale_error": 0.03, "yaw_drift_rps": 0.004}},
    "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
    "scene": {"maze": {"n_gaussians": 200_000, "seed": 0}},
    "teleop": {"max_linear_mps": 0.22, "max_angular_rps": 2.0, "lease_timeout_s": 30.0,
               "ramp_linear_mps_per_tick": 0.05, "ramp_angular_rps_per_tick": 0.5},
}


def child(out: pathlib.Path) -> None:
    """In the checkout under test: serve, run P01's three trials, write the series to `out`."""
    import yaml

    from rf.config import parse_config
    from rf.sim.driver import heading_command
    from rf.study.design import load_study
    from server.auth import AuthPolicy
    from server.runtime import Runtime
    from server.study import StudyRunner
    from server.threaded import ThreadedServer, free_port

    tmp = pathlib.Path(tempfile.mkdtemp(prefix="rf-study-pose-"))
    data = yaml.safe_load((REPO / "configs" / "study_paper.yaml").read_text())
    data["results_dir"] = str(tmp / "results")
    for condition in data["conditions"].values():
        condition["max_linear_mps"], condition["max_angular_rps"] = CAP_LINEAR, CAP_ANGULAR
    (tmp / "study.yaml").write_text(yaml.safe_dump(data))
    runtime = Runtime(parse_config({**STUDY_SIM, "server": {"viser_port": free_port()}}, REPO / "configs"))
    runtime.study = StudyRunner(runtime, load_study(tmp / "study.yaml"))
    server = ThreadedServer(runtime, AuthPolicy(None, loopback=True), start_timeout_s=300)
    http = server.http
    series: list[dict] = []
    stop = threading.Event()
    lease_id = http.post("/api/v1/lease/acquire", json={"holder": "P01"}).json()["lease_id"]

    def drive() -> None:
        while not stop.is_set():
            before_s = runtime.link.now_s()
            state = http.get("/api/v1/state").json()
            after_s = runtime.link.now_s()
            goals = http.get("/api/v1/goals").json()
            study, pose, truth = state["study"], state["pose_world"], state["truth_pose_world"]
            if study and study["phase"] == "running" and pose and truth:
                series.append({
                    "trial": study["trial_id"], "error_m": math.hypot(pose["x_m"] - truth["x_m"], pose["y_m"] - truth["y_m"]),
                    "request_sim_s": after_s - before_s, "lag_s": state["link_lag_s"], "link_stamp_s": state["link_stamp_s"],
                    "pose_stamp_s": state.get("pose_stamp_s"), "speed_mps": state["linear_mps"],
                    "correction_m": state["localise"]["correction_m"], "localise": state["localise"]["status"],
                    "load": os.getloadavg()[0]})
            linear = angular = 0.0
            if goals["active_route"] and goals["next_index"] is not None and pose:
                gx, gy = goals["routes"][goals["active_route"]][goals["next_index"]]
                linear, angular = heading_command((pose["x_m"], pose["y_m"], pose["yaw_rad"]), (gx, gy),
                                                  CAP_LINEAR, CAP_ANGULAR)
            http.post("/api/v1/drive", json={"lease_id": lease_id, "linear_mps": linear, "angular_rps": angular,
                                             "lifetime_s": 0.3})
            time.sleep(0.02)

    driver = threading.Thread(target=drive, daemon=True)
    driver.start()
    try:
        http.post("/api/v1/study/participant", json={"participant": 1, "lease_id": lease_id})
        for _ in range(3):
            deadline = time.monotonic() + 300
            while http.get("/api/v1/study").json()["phase"] not in ("ready", "done") and time.monotonic() < deadline:
                time.sleep(0.2)  # (the last trial's end: preparing the next)
            r = http.post("/api/v1/study/start", json={"lease_id": lease_id})
            assert r.status_code == 200, r.text
            time.sleep(1.0)
            while http.get("/api/v1/study").json()["phase"] == "running" and time.monotonic() < deadline:
                time.sleep(0.2)
    finally:
        stop.set()
        driver.join(5)
        server.close()
    out.write_text(json.dumps({"series": series, "start_errors_m": runtime.study.start_errors_m}))


def summarise(code: pathlib.Path, raw: dict, busy: int) -> dict:
    import numpy as np

    trials = {}
    for name in sorted({s["trial"] for s in raw["series"]}):
        rows = [s for s in raw["series"] if s["trial"] == name]
        errors = np.array([s["error_m"] for s in rows])
        worst = rows[int(errors.argmax())]
        trials[name] = {"samples": len(rows), "median_error_cm": float(np.median(errors) * 100),
                        "max_error_cm": float(errors.max() * 100), "worst": worst,
                        "max_request_sim_s": max(s["request_sim_s"] for s in rows),
                        "max_lag_s": max(s["lag_s"] or 0.0 for s in rows)}
    errors = np.array([s["error_m"] for s in raw["series"]])
    spans = np.array([s["request_sim_s"] for s in raw["series"]])
    return {"code": str(code), "busy_loops": busy, "load_median": float(np.median([s["load"] for s in raw["series"]])),
            "trials": trials, "start_errors_m": raw["start_errors_m"],
            "corr_error_vs_request_span": float(np.corrcoef(errors, spans)[0, 1]) if len(errors) > 2 else None}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--code", type=pathlib.Path, action="append", help="checkout(s) to run (default: this one)")
    parser.add_argument("--busy", type=int, default=2 * (os.cpu_count() or 1))
    parser.add_argument("--out", type=pathlib.Path, default=REPO / "bench" / "results" / "study_pose_load.json")
    parser.add_argument("--child", type=pathlib.Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args.child)
        return
    results = []
    for code in args.code or [REPO]:
        code = code.resolve()
        raw_path = pathlib.Path(tempfile.mkstemp(suffix=".json")[1])
        loops = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
        try:
            subprocess.run([sys.executable, str(REPO / "bench" / "bench_study_pose.py"), "--child", str(raw_path)],
                           cwd=code, env={**os.environ, "PYTHONPATH": str(code)}, check=True, timeout=1500)
        finally:
            for loop in loops:
                loop.kill()
        result = summarise(code, json.loads(raw_path.read_text()), args.busy)
        print(json.dumps({k: v for k, v in result.items()}, indent=1), flush=True)
        results.append(result)
    args.out.parent.mkdir(exist_ok=True)
    args.out.write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
