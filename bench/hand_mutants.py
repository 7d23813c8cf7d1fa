"""Hand-made bugs: does a plausible regression in the guarded modules fail the tests meant to catch it?

mutmut's operators (a flipped comparison, a changed constant) are not the bugs people write; these
are: a check dropped, a sign lost, a step reordered. Each bug below is one small patch (an exact
`old` → `new` text replacement in one file); it is applied to a staged copy of the tree
(build/hand_mutants/tree), the named tests are run there, and the patch is reverted. A bug is
"caught" when pytest reports a failure (exit 1). The same selections are first run on the unpatched
copy: a selection that fails there would make every bug it runs look caught, so its bugs are
reported as "baseline-failed" instead.

    python bench/hand_mutants.py [--only name,name] [--out bench/results/hand_mutants.json]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import pathlib
import shutil
import subprocess
import sys
import time

REPO = pathlib.Path(__file__).resolve().parent.parent
COPIED = ("rf", "server", "tests", "configs", "web", "pyproject.toml")


@dataclasses.dataclass(frozen=True)
class Bug:
    name: str
    what: str  # the regression, in words
    file: str
    old: str
    new: str
    tests: tuple[str, ...]


BUGS = (
    Bug("ws_origin_unchecked", "websockets skip the Origin check (treated like a GET)",
        "server/security.py",
        "if not is_ws and (method not in STATE_CHANGING or single_robot_path(path) in ALWAYS_OPEN_PATHS):",
        "if method not in STATE_CHANGING or single_robot_path(path) in ALWAYS_OPEN_PATHS:",
        ("tests/test_live_points_guard.py", "tests/test_browser_guard.py")),
    Bug("state_change_origin_unchecked_on_stop_paths_prefix", "every /api/v1/st… path passes the Origin check, not just stop and e-stop",
        "server/security.py",
        "or single_robot_path(path) in ALWAYS_OPEN_PATHS):",
        "or single_robot_path(path).startswith(\"/api/v1/st\")):",
        ("tests/test_browser_guard.py", "tests/test_token_rules.py")),
    Bug("private_peer_counts_as_loopback", "a LAN peer (192.168/16, 10/8) gets the loopback byte ceiling lifted",
        "server/security.py",
        "ipaddress.ip_address(client.host).is_loopback",
        "ipaddress.ip_address(client.host).is_private",
        ("tests/test_live_points_guard.py",)),
    Bug("cookie_secure_never", "the token cookie never carries Secure, under TLS too",
        "server/app.py",
        "secure=request.url.scheme == \"https\")",
        "secure=request.url.scheme == \"wss\")",
        ("tests/test_token_rules.py",)),
    Bug("every_api_socket_opens_without_token", "in token mode every /api/ websocket opens without the token (not only teleop)",
        "server/auth.py",
        "return path == TELEOP_SOCKET or self.open_viewing",
        "return path.startswith(\"/api/\") or self.open_viewing",
        ("tests/test_token_mode.py",)),
    Bug("caps_route_drops_token_dependency", "PUT /api/v1/teleop/caps loses its require_token dependency (the token gate still refuses in front)",
        "server/routes/api.py",
        '@robot_router.put("/teleop/caps", response_model=Ok, dependencies=auth, responses=refusals(401, 409, 415))',
        '@robot_router.put("/teleop/caps", response_model=Ok, responses=refusals(401, 409, 415))',
        ("tests/test_token_rules.py",)),
    Bug("view_route_drops_token_dependency", "PUT /api/v1/view (the layers) loses its require_token dependency",
        "server/routes/api.py",
        '@router.put("/view", response_model=Ok, dependencies=auth, responses=refusals(401, 409, 415, 503))',
        '@router.put("/view", response_model=Ok, responses=refusals(401, 409, 415, 503))',
        ("tests/test_token_rules.py",)),
    Bug("recording_start_drops_token_dependency", "POST /api/v1/recording/start loses its require_token dependency",
        "server/routes/recording.py",
        '@router.post("/recording/start", response_model=RecordingStatus, dependencies=auth,',
        '@router.post("/recording/start", response_model=RecordingStatus,',
        ("tests/test_token_rules.py",)),
    Bug("study_abort_drops_token_dependency", "POST /api/v1/study/abort loses its require_token dependency",
        "server/routes/study.py",
        '@router.post("/abort", response_model=StudyStatus, dependencies=auth)',
        '@router.post("/abort", response_model=StudyStatus)',
        ("tests/test_token_rules.py",)),
    Bug("gate_lets_state_changes_with_a_query_token_through", "the token gate passes any request naming ?token= (not only GET /), whatever the token",
        "server/auth.py",
        'if path == "/" and method in READ_ONLY_METHODS and "token" in query:',
        'if "token" in query:',
        ("tests/test_auth_unit.py",)),
    Bug("ws_estop_needs_token", "an e-stop over the teleop websocket is refused without the token",
        "server/routes/teleop_ws.py",
        "        if kind == \"estop\":\n",
        "        if kind == \"estop\" and self.may_view:\n",
        ("tests/test_token_rules.py",)),
    Bug("angular_cap_one_sided", "the angular cap bounds only counter-clockwise turns (sign lost)",
        "rf/robot/arbiter.py",
        "max(-max_angular_rps, min(max_angular_rps, drive.angular_rps)),",
        "min(max_angular_rps, drive.angular_rps),",
        ("tests/test_arbiter.py",)),
    Bug("jump_gate_skipped_for_a_good_fit", "a well-fitting registration bypasses the max_jump_m gate",
        "rf/localise/localiser.py",
        "if jump > cfg.max_jump_m:",
        "if jump > cfg.max_jump_m and fitness < 0.9:",
        ("tests/test_localise_gates.py",)),
    Bug("fitness_against_inlier_m_not_squared", "fitness compares squared distances against inlier_m (not inlier_m²)",
        "rf/localise/localiser.py",
        "np.asarray(sq) <= cfg.inlier_m**2",
        "np.asarray(sq) <= cfg.inlier_m",
        ("tests/test_localise_gates.py",)),
    Bug("shown_turn_bounded_one_way", "the shown correction's turn is rate-bounded only counter-clockwise",
        "rf/localise/planar.py",
        "turn = max(-max_turn_rad, min(max_turn_rad, delta.dyaw_rad * fraction))",
        "turn = min(max_turn_rad, delta.dyaw_rad * fraction)",
        ("tests/test_localise_gates.py",)),
    Bug("reset_keeps_the_estimate", "reset() resets the shown correction but not the estimate (it glides back)",
        "rf/localise/localiser.py",
        "self._T_est = self._T_shown = self.T_start if T_world_odom is None else planar(T_world_odom)",
        "self._T_shown = self.T_start if T_world_odom is None else planar(T_world_odom)",
        ("tests/test_localise_gates.py",)),
    Bug("changes_grow_within_cluster_radius", "change highlighting grows within the speckle cluster radius, not threshold_m",
        "rf/localise/changes.py",
        "distance_upper_bound=cfg.threshold_m)",
        "distance_upper_bound=cfg.cluster_radius_m)",
        ("tests/test_localise_changes.py",)),
    Bug("opencr_stale_zero_not_retried", "OpenCR: the watchdog is disarmed before its zero is written, so a lost zero is not sent again",
        "rf/links/opencr.py",
        "        self._write(ADDR_CMD_VELOCITY, bytes(24))  # an unanswered write leaves the watch armed: retried\n"
        "        self._watchdog.reset()\n",
        "        self._watchdog.reset()\n"
        "        self._write(ADDR_CMD_VELOCITY, bytes(24))  # an unanswered write leaves the watch armed: retried\n",
        ("tests/test_opencr.py",)),
    Bug("opencr_silent_board_never_down", "OpenCR: a board that stops answering is only logged, never reported down",
        "rf/links/opencr.py",
        "self._lost(OpencrError(f\"{cfg.port}: {self._failures} requests in a row went unanswered\"))",
        "log.warning(\"%s: %d requests in a row went unanswered\", cfg.port, self._failures)",
        ("tests/test_opencr.py",)),
    Bug("recorder_close_drops_the_queue", "the recorder's writer thread stops at close() without writing what is queued",
        "rf/record/recorder.py",
        "        while True:\n            with self._sink_lock:\n",
        "        while True:\n            if self._stop.is_set():\n                return\n            with self._sink_lock:\n",
        ("tests/test_record.py::test_close_writes_every_command_and_event_queued_before_it",
         "tests/test_record.py::test_a_stalled_writer_drops_only_frames_and_never_blocks_the_callers")),
    Bug("participant_placed_while_moving", "selecting a participant places the robot without stopping it first",
        "server/study.py",
        "        rt.arbiter.stop()\n        self._wait_stopped()\n",
        "",
        ("tests/test_study_runner.py",)),
    Bug("view_connecting_in_a_locked_trial_not_locked", "a 3D view connecting during a camera-locked trial comes up free",
        "server/viewer/view.py",
        "        if self.camera_lock is not None:\n            self.set_camera_mode(client.client_id, self.camera_lock)\n",
        "",
        ("tests/test_study_runner.py",)),
)


def stage(where: pathlib.Path) -> None:
    shutil.rmtree(where, ignore_errors=True)
    where.mkdir(parents=True)
    for name in COPIED:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, where / name, symlinks=True,
                            ignore=shutil.ignore_patterns("__pycache__", "*.pyc", "node_modules"))
        elif src.is_file():
            shutil.copy2(src, where / name)


def pytest(where: pathlib.Path, tests: tuple[str, ...], timeout_s: float) -> tuple[int, float, str]:
    env = os.environ | {"PYTHONDONTWRITEBYTECODE": "1"}
    t0 = time.monotonic()
    try:
        done = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests],
                              cwd=where, env=env, text=True, capture_output=True, timeout=timeout_s)
        rc, out = done.returncode, done.stdout + done.stderr
    except subprocess.TimeoutExpired as exc:
        rc, out = -1, f"timed out after {timeout_s:.0f} s\n{exc.stdout or ''}"
    lines = [line for line in out.splitlines() if line.startswith(("FAILED", "ERROR")) or " passed" in line
             or " failed" in line or "timed out" in line]
    return rc, round(time.monotonic() - t0, 1), "\n".join(lines[-4:])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", default="", help="comma-separated bug names (default: all)")
    parser.add_argument("--out", type=pathlib.Path, default=REPO / "bench" / "results" / "hand_mutants.json")
    parser.add_argument("--timeout-s", type=float, default=600.0)
    args = parser.parse_args()
    bugs = [b for b in BUGS if not args.only or b.name in args.only.split(",")]
    where = REPO / "build" / "hand_mutants" / "tree"
    stage(where)
    for bug in bugs:  # every patch must apply to this tree, exactly once
        count = (where / bug.file).read_text().count(bug.old)
        if count != 1:
            raise SystemExit(f"{bug.name}: its text occurs {count} times in {bug.file}, not once")
    baseline: dict[tuple[str, ...], dict] = {}
    for tests in dict.fromkeys(b.tests for b in bugs):
        rc, seconds, summary = pytest(where, tests, args.timeout_s)
        baseline[tests] = {"tests": list(tests), "rc": rc, "seconds": seconds, "summary": summary}
        print(f"baseline {' '.join(tests)}: rc {rc} in {seconds} s", flush=True)
    results = []
    for bug in bugs:
        path = where / bug.file
        original = path.read_text()
        path.write_text(original.replace(bug.old, bug.new))
        try:
            rc, seconds, summary = pytest(where, bug.tests, args.timeout_s)
        finally:
            path.write_text(original)
        if baseline[bug.tests]["rc"] != 0:
            outcome = "baseline-failed"
        else:
            outcome = {0: "survived", 1: "caught"}.get(rc, f"error (pytest exit {rc})")
        print(f"{bug.name}: {outcome} in {seconds} s", flush=True)
        results.append({"name": bug.name, "what": bug.what, "file": bug.file,
                        "patch": {"old": bug.old, "new": bug.new}, "tests": list(bug.tests),
                        "outcome": outcome, "seconds": seconds, "pytest": summary})
    if args.only and args.out.exists():  # a rerun of some bugs keeps the others' last results
        rerun = {r["name"] for r in results}
        kept = [r for r in json.loads(args.out.read_text())["results"] if r["name"] not in rerun
                and any(b.name == r["name"] for b in BUGS)]
        order = {b.name: i for i, b in enumerate(BUGS)}
        results = sorted(kept + results, key=lambda r: order.get(r["name"], len(order)))
        for entry in json.loads(args.out.read_text())["baseline"]:  # and the selections' clean runs
            baseline.setdefault(tuple(entry["tests"]), entry)
    caught = sum(r["outcome"] == "caught" for r in results)
    report = {
        "when_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "machine": "2-core shared dev box", "loadavg": pathlib.Path("/proc/loadavg").read_text().split()[:3],
        "caught": caught, "bugs": len(results), "baseline": list(baseline.values()), "results": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2, ensure_ascii=False) + "\n")
    print(f"{caught}/{len(results)} caught; wrote {args.out}")
    return 0 if caught == len(results) else 1


if __name__ == "__main__":
    sys.exit(main())
