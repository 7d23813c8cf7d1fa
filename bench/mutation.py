"""Mutation testing of the safety core with mutmut: score, survivors and their triage.

Each group is a few modules and the test files that hold them (per module, so a mutant of the
arbiter does not wait for the API tests' live server and the run fits in minutes on 2 cores). A group runs in a staged copy of the tree under build/mutate/<group>/ with its own
`[tool.mutmut]` section; mutmut copies that again into mutants/, swaps each function for a
trampoline and runs, per mutant, only the selected tests that reach the mutated function.

mutmut leaves decorated functions alone; it runs here through bench/mutmut_decorated.py, which
also mutates FastAPI routes (`@router.post(...)` and the like) and property getters, so the
routes' own bodies (their auth, refusals and state changes) are mutated like any function.
Groups list the functions that count by mutant-name globs; a route's mutants are named after the
route function (`server.routes.api.x_set_caps__mutmut_3`).

Every survivor needs a verdict in bench/mutation_triage.json — "test-missing" (then add the
test) or "equivalent" with a one-line reason — keyed by mutant name and checked against the
mutant's diff, so a verdict goes stale when the code under it changes. Writes
bench/results/mutation.json (or --out): a run of some groups replaces only those groups there,
each with when it ran, its seconds, the 1-minute load before and after and the runs it replaced
(`earlier_runs`: a group's before and after); `--functions` reruns some functions and merges
them onto the group's last full run when that run scored the same source (`files_sha`).

    python bench/mutation.py [--groups robot,teleop] [--functions GLOB,...] [--tree DIR] [--out FILE] [--max-children 2] [--no-run]

`--tree` scores another checkout (a `git archive` of an older commit, for a before/after).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import fnmatch
import hashlib
import json
import os
import pathlib
import shutil
import subprocess
import sys
import time

REPO = pathlib.Path(__file__).resolve().parent.parent
TRIAGE = REPO / "bench" / "mutation_triage.json"
# bench/: tests/test_recorder_behind.py writes its figure to bench/results/.
COPIED = ("rf", "server", "tests", "configs", "web", "bench", "pyproject.toml")
# Lines whose only content is a log call or a schema description: not behaviour the tests hold.
DO_NOT_MUTATE_PATTERNS = (r"^\s*log\.(debug|info|warning|exception)\(", r"description=")
# mutmut ends a mutant's run after (its tests' stats-run seconds + 1) × this, in wall-clock seconds
# (twice that in CPU seconds). Its default, 15, let a mutant that deadlocks the OpenCR link's I/O
# thread hold a worker for over two minutes. A timeout counts as killed, so it must not cut a
# slow-but-passing run short: with 3 every group leaves the same survivors as with 5 (which took
# 12 s of each live-points mutant whose test then waits for a cloud that never comes).
TIMEOUT_MULTIPLIER = 3.0
# mutmut's exit-code meanings (mutmut.stats.status_by_exit_code), grouped for the score. "segfault"
# is a test run that died of SIGSEGV (the mutant crashed it: None handed to small_gicp's C++) or of
# SIGKILL (the runner's kill after the CPU limit): either way the selected tests did not pass.
KILLED = {"killed", "timeout", "caught by type check", "segfault"}
# tests/support.py's wait_for bound where a test names none (5 s for a loaded CI machine). Here the
# only load is the run's own children, and the waits are for threads in the test's process that
# answer in milliseconds; a mutant that breaks what a test waits for costs the whole bound (most of
# the OpenCR link's and the recorder's kills took the 5 s).
TEST_WAIT_S = 2.0


@dataclasses.dataclass(frozen=True)
class Group:
    name: str
    files: tuple[str, ...]  # modules to mutate, repository paths
    tests: tuple[str, ...]  # test files that hold them
    functions: tuple[str, ...]  # mutant-name globs: which functions of `files` count
    # mutmut's process_isolation: "fork" forks each mutant's run from the process that ran the
    # stats; "forkserver" from a server that only collected the tests (for tests that start
    # something not fork-safe: foxglove-sdk's runtime threads, once started, are gone in a fork).
    process_isolation: str = "fork"
    # Test runs at once, where not --max-children: more than the cores for tests that mostly wait.
    max_children: int | None = None


GROUPS = (
    # The arbiter and the lease (not the Burger's model and mesh: the twin's geometry, drawn by the views).
    Group("robot", ("rf/robot/arbiter.py", "rf/robot/lease.py"), ("tests/test_arbiter.py", "tests/test_lease.py"),
          ("rf.robot.arbiter.*", "rf.robot.lease.*")),
    # (Before tests/test_command_watchdog.py, the watchdog's unit test lived in test_opencr.py.)
    Group("watchdog", ("rf/links/command_watchdog.py",),
          ("tests/test_command_watchdog.py", "tests/test_opencr.py::test_command_watchdog_fires_only_for_a_stale_moving_command"),
          ("rf.links.command_watchdog.*",)),
    Group("pose_buffer", ("rf/fusion/pose_buffer.py",), ("tests/test_fusion_pose_buffer.py",),
          ("rf.fusion.pose_buffer.*",)),
    # The teleop websocket's command path (not its telemetry loop) and, of the REST routes'
    # helpers, the refusal codes and the e-stop reason. tests/test_server_api.py drives the same
    # code against the simulator over a real socket; too slow to run per mutant.
    Group("teleop", ("server/routes/teleop_ws.py", "server/routes/api.py"),
          ("tests/test_teleop_ws.py",
           "tests/test_server_api.py::test_transit_delay_learns_the_offset_and_flags_late_messages",
           "tests/test_server_api.py::test_transit_delay_refuses_non_finite_stamps_and_keeps_checking"),
          tuple(f"server.routes.teleop_ws.{f}__mutmut_*" for f in (
              "x__first_error", "xǁTransitDelayǁ__init__", "xǁTransitDelayǁdelay_ms", "xǁ_Sessionǁ__init__",
              "xǁ_Sessionǁsend", "xǁ_Sessionǁ_drive_allowed", "xǁ_Sessionǁhandle", "xǁ_Sessionǁclose",
              # Reached from handle: the e-stop reset (its reply and audit), the e-stop's sender and
              # the lease label credited with it, the driving edges' audit. Not state_loop (telemetry).
              "xǁ_Sessionǁ_reset_estop", "xǁ_Sessionǁ_own_lease_label", "xǁ_Sessionǁ_audit_motion",
              "xǁ_Sessionǁsender"))
          + ("server.routes.api.x_http_error__mutmut_*", "server.routes.api.x__estop_reason__mutmut_*")),
    # The routes themselves (decorated: bench/mutmut_decorated.py): auth, refusals, state changes,
    # the live-points stream, the teleop socket's route. Not here: render.py (its bounds are
    # tests/test_server_security.py's over a real server), viewer_proxy.py (the relay, held by the
    # browser tests), xr.py (files and ETags, tests/test_xr_routes.py), foxglove_proxy.py (a byte
    # relay, tests/test_foxglove_proxy.py against foxglove-sdk) and ws_frames.py (frame limits, the
    # teleop group's tests/test_teleop_ws.py). Of api.py, the listed routes (the helpers they call
    # are counted where they are reached: http_error in the teleop group), with _views_of (a console
    # tag's views, 404 for none) and _goals_response, and runtime_of/runtime_of_name,
    # which pick each call's robot (the default one, or the fleet's named one: 404 naming the served
    # ones). Of recording.py, the recording and replay routes and _replay (409 unless replaying).
    # robots.py: the robots listing and the per-robot routes' 404 (server.fleet's robots).
    Group("routes", tuple(f"server/routes/{m}.py" for m in (
              "api", "robots", "recording", "study", "live_points", "teleop_ws", "session")),
          ("tests/test_routes_unit.py", "tests/test_token_rules.py", "tests/test_live_points_guard.py",
           "tests/test_teleop_ws.py"),
          tuple(f"server.routes.api.x_{f}__mutmut_*" for f in (
              "get_state", "drive", "stop", "estop", "estop_reset", "localise_reset", "lease_acquire",
              "lease_release", "set_caps", "set_camera", "set_view", "select_goals", "runtime_of", "runtime_of_name",
              "set_xr_mode", "get_stream", "set_stream", "set_splats", "_views_of", "get_goals", "_goals_response",
              "_viewer", "refuse_camera_change", "refuse_during_trial"))
          + ("server.routes.robots.*", "server.routes.recording.x_recording_*", "server.routes.recording.x_replay_*",
             "server.routes.recording.x__replay__mutmut_*", "server.routes.study.*",
             "server.routes.live_points.*", "server.routes.teleop_ws.x_teleop__mutmut_*", "server.routes.session.*")),
    Group("security", ("server/security.py", "server/auth.py"),
          ("tests/test_server_security.py::test_browser_guard_unit", "tests/test_browser_guard.py",
           "tests/test_auth_unit.py", "tests/test_token_rules.py", "tests/test_live_points_guard.py"),
          ("server.security.*", "server.auth.*")),
    Group("study", ("server/study.py",), ("tests/test_study_runner.py", "tests/test_token_rules.py"),
          tuple(f"server.study.xǁStudyRunnerǁ{f}__mutmut_*" for f in (
              "select_participant", "start", "abort", "_prepare", "_end", "trial"))),
    # Not config.py (pydantic bounds), target.py (the map build, tests/test_localise.py, minutes a
    # run) nor evaluate.py (bench metrics).
    Group("localise", ("rf/localise/localiser.py", "rf/localise/planar.py", "rf/localise/planar_gicp.py",
                       "rf/localise/changes.py"),
          # Of test_localise_changes.py, the synthetic ones (not the maze's: 0.7 to 4 s a run).
          ("tests/test_localise_gates.py", "tests/test_planar_gicp.py", "tests/test_change_mask.py",
           "tests/test_localise_changes.py::test_growing_reaches_threshold_m_from_a_seed_not_only_the_cluster_radius",
           "tests/test_localise_changes.py::test_speckle_filter_drops_isolated_points",
           "tests/test_localise_changes.py::test_highlight_colour_only_with_the_layer_on",
           "tests/test_localise_changes.py::test_moved_box_moves_in_the_world_at_its_time",
           "tests/test_localise_changes.py::test_extra_box_config_errors_name_the_problem",
           "tests/test_localise.py::test_delta_at_and_apply_at_are_inverse"),
          ("rf.localise.localiser.*", "rf.localise.planar.*", "rf.localise.planar_gicp.*", "rf.localise.changes.*")),
    # Its tests mostly wait on the board's real-time replies and periods (19 s of wall clock for 5.5 s
    # of CPU): six at once on the 2 cores.
    Group("opencr", ("rf/links/opencr.py",), ("tests/test_opencr.py",), ("rf.links.opencr.*",), max_children=6),
    # The writer (what each listener writes, what is dropped, flushes and stats, failures,
    # close()); not channels.py/reader.py/export.py (encoding and decoding: tests/test_record.py's
    # session round trip, a minute a run), cli.py or config.py. Of test_recorder_behind.py, not
    # the ten simulated minutes (7 s a run, reaching 32 of the 42 functions: it made every
    # surviving mutant cost 7 s; tests/test_recorder_messages.py's four seconds hold the flushes
    # and stats in 0.1 s) nor the two that time a slow frame encode or a runtime (9 s and 5 s).
    Group("record", ("rf/record/recorder.py", "rf/record/sinks.py"),
          ("tests/test_recorder_messages.py",
           "tests/test_record.py::test_a_stalled_writer_drops_only_frames_and_never_blocks_the_callers",
           "tests/test_record.py::test_close_writes_every_command_and_event_queued_before_it",
           "tests/test_record.py::test_exports_give_the_corrected_and_the_odometry_trajectory",
           "tests/test_recorder_behind.py::test_a_failing_recorder_reports_itself_and_the_callers_carry_on",
           "tests/test_recorder_behind.py::test_a_late_writer_records_the_correction_shown_with_each_sample",
           "tests/test_recorder_behind.py::test_a_failing_frame_writer_stops_the_message_writer_too_and_nothing_queues_after"),
          ("rf.record.recorder.*", "rf.record.sinks.xǁSinkǁ*", "rf.record.sinks.xǁMcapSinkǁ*")),
    # The live Foxglove sink: tests/test_record_foxglove_live.py's client on the sink alone (0.2 s;
    # test_record.py's test_foxglove_live_serves_the_same_channels runs a sim session for it). A
    # group of its own, run from a fork server: foxglove-sdk's runtime threads, once started, are
    # gone in a fork; the recorder's mutants fork from the stats run instead, whose warm caches
    # (numba, codecs) a fork server's children each build again (in one group from a fork server
    # the two took 1245 s at load 5-10; apart, 556 + 33 s at load 1.6-3.3).
    Group("foxglove_live", ("rf/record/sinks.py",), ("tests/test_record_foxglove_live.py",),
          ("rf.record.sinks.xǁFoxgloveLiveSinkǁ*",), process_isolation="forkserver"),
)


def toml_list(values: tuple[str, ...] | list[str]) -> str:
    return "[" + ", ".join(json.dumps(v) for v in values) + "]"


def present_tests(group: Group, tree: pathlib.Path) -> list[str]:
    """The group's test files (and `file::test` ids) that `tree` has: a tree of another commit may lack some."""
    present = []
    for test in group.tests:
        path, _, name = test.partition("::")
        if (tree / path).is_file() and (not name or f"def {name}(" in (tree / path).read_text()):
            present.append(test)
    return present


def stage(group: Group, tree: pathlib.Path, root: pathlib.Path) -> pathlib.Path:
    """A fresh copy of `tree` with this group's mutmut config; returns its directory."""
    where = root / group.name
    shutil.rmtree(where, ignore_errors=True)
    where.mkdir(parents=True)
    for name in COPIED:
        src = tree / name
        if src.is_dir():
            shutil.copytree(src, where / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        elif src.is_file():
            shutil.copy2(src, where / name)
    tests = present_tests(group, tree)
    if not tests:  # an empty selection would make mutmut run the whole suite
        raise SystemExit(f"group {group.name}: none of its tests {group.tests} is in {tree}")
    config = "\n".join([
        "", "[tool.mutmut]",
        f'source_paths = {toml_list(["rf", "server"])}',
        f"only_mutate = {toml_list(group.files)}",
        f'also_copy = {toml_list(["configs", "web", "bench"])}',
        f"pytest_add_cli_args_test_selection = {toml_list(tests)}",
        f"timeout_multiplier = {TIMEOUT_MULTIPLIER}",
        f'process_isolation = "{group.process_isolation}"',
        "do_not_mutate_patterns = [" + ", ".join("'" + p + "'" for p in DO_NOT_MUTATE_PATTERNS) + "]",
        "",
    ])
    with open(where / "pyproject.toml", "a", encoding="utf-8") as f:
        f.write(config)
    return where


def mutmut(where: pathlib.Path, *args: str, log: pathlib.Path | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "CI"} | {"PYTHONDONTWRITEBYTECODE": "1",
                                                                 "RF_TEST_WAIT_S": str(TEST_WAIT_S)}
    out = open(log, "w", encoding="utf-8") if log else subprocess.PIPE
    try:
        return subprocess.run([sys.executable, str(REPO / "bench" / "mutmut_decorated.py"), *args], cwd=where, env=env, text=True,
                              stdout=out, stderr=subprocess.STDOUT)
    finally:
        if log:
            out.close()


def statuses(where: pathlib.Path, group: Group) -> dict[str, str]:
    """mutant name → mutmut status, for the mutants of the group's functions."""
    from mutmut.stats import status_by_exit_code

    found: dict[str, str] = {}
    for meta in sorted((where / "mutants").rglob("*.py.meta")):
        for name, code in json.loads(meta.read_text())["exit_code_by_key"].items():
            if any(fnmatch.fnmatchcase(name, pattern) for pattern in group.functions):
                found[name] = status_by_exit_code[code]
    return found


def diff_of(where: pathlib.Path, name: str) -> str:
    """The mutant's changed lines (mutmut's own diff, without the file header and context)."""
    from mutmut.configuration import reset_config
    from mutmut.mutation.diff_apply import get_diff_for_mutant

    cwd = os.getcwd()
    os.chdir(where)  # mutmut reads its config and the mutants from the working directory
    try:
        reset_config()
        shown = get_diff_for_mutant(name)
    finally:
        os.chdir(cwd)
    return "\n".join(line for line in shown.splitlines()
                     if line[:1] in "-+" and not line.startswith(("---", "+++"))).strip()


def files_sha(group: Group, tree: pathlib.Path) -> str:
    """A hash of the group's mutated files: a partial rerun merges only onto a run of the same source."""
    digest = hashlib.sha256()
    for pattern in group.files:
        for path in sorted(tree.glob(pattern)):
            if path.is_file() and path.suffix == ".py":
                digest.update(str(path.relative_to(tree)).encode() + b"\0" + path.read_bytes())
    return digest.hexdigest()[:16]


def loadavg() -> float:
    return float(pathlib.Path("/proc/loadavg").read_text().split()[0])


def run_group(group: Group, tree: pathlib.Path, root: pathlib.Path, max_children: int, run: bool = True) -> tuple[dict, dict[str, str]]:
    """(the group's result, mutant name → status of the mutants this run scored)."""
    where = root / group.name
    seconds = None
    load = None
    if run:
        where = stage(group, tree, root)
        t0 = time.monotonic()
        load_before = loadavg()
        done = mutmut(where, "run", "--max-children", str(max_children), *group.functions, log=where / "mutmut.log")
        seconds = round(time.monotonic() - t0, 1)
        load = {"before": load_before, "after": loadavg()}
        if done.returncode != 0:
            raise SystemExit(f"mutmut failed for group {group.name} (exit {done.returncode}); see {where / 'mutmut.log'}")
    found = {name: status for name, status in statuses(where, group).items() if status != "not checked"}
    if not found:
        raise SystemExit(f"group {group.name}: no mutants found for {group.functions}")
    result = {"files": list(group.files), "tests": present_tests(group, tree), "functions": list(group.functions),
              "files_sha": files_sha(group, tree), "when_utc": now_utc(), "seconds": seconds,
              "load_1min": load, "max_children": max_children}
    return result, found


def score(result: dict, found: dict[str, str], where: pathlib.Path, triage: dict[str, dict]) -> dict:
    """Fill `result` with the counts and the triaged survivors of `found` (every mutant of the group)."""
    counts: dict[str, int] = {}
    for status in found.values():
        counts[status] = counts.get(status, 0) + 1
    survivors = []
    for name, status in sorted(found.items()):
        if status in KILLED:
            continue
        diff = diff_of(where, name)
        verdict = triage.get(name)
        if verdict is None or verdict.get("diff") != diff:
            verdict = {"verdict": "untriaged", "reason": "no verdict in bench/mutation_triage.json for this diff"}
        survivors.append({"mutant": name, "status": status, "diff": diff,
                          "verdict": verdict["verdict"], "reason": verdict["reason"]})
    killed = sum(n for s, n in counts.items() if s in KILLED)
    # Every mutant not plainly killed, by name: with `mutants` that is the whole run, so a rerun of
    # some functions (--functions) can be merged exactly onto it.
    not_killed = {name: status for name, status in sorted(found.items()) if status != "killed"}
    return result | {"mutants": len(found), "killed": killed, "counts": counts, "score": killed / len(found),
                     "survivors": survivors, "not_killed": not_killed}


def merged(previous: dict, found: dict[str, str], names: dict[str, str]) -> dict[str, str]:
    """Every mutant's status: the previous full run's (`names`: all its mutants' names) with `found` over it.
    Only the group's own mutants count: a --functions glob wider than the group's functions (every
    method of a class) also reruns functions the group leaves out, and those are not its score."""
    statuses = {name: previous.get("not_killed", {}).get(name, "killed") for name in names}
    return statuses | {name: status for name, status in found.items() if name in statuses}


def now_utc() -> str:
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--groups", default=",".join(g.name for g in GROUPS), help="comma-separated group names")
    parser.add_argument("--tree", type=pathlib.Path, default=REPO, help="the source tree to test (default: this one)")
    parser.add_argument("--out", type=pathlib.Path, default=REPO / "bench" / "results" / "mutation.json")
    parser.add_argument("--max-children", type=int, default=2)
    parser.add_argument("--no-run", action="store_true", help="re-score the last run's results under build/mutate")
    parser.add_argument("--functions", default="",
                        help="comma-separated mutant-name globs: only these of the group's functions (a quick rerun of some)")
    args = parser.parse_args()
    by_name = {g.name: g for g in GROUPS}
    unknown = [n for n in args.groups.split(",") if n not in by_name]
    if unknown:
        parser.error(f"unknown group(s) {unknown}; known: {sorted(by_name)}")
    triage = {k: v for k, v in json.loads(TRIAGE.read_text()).items() if not k.startswith("_")} if TRIAGE.exists() else {}
    root = args.tree.resolve() / "build" / "mutate"
    # A run of some groups keeps the other groups' last results in the report (each with its own
    # when_utc, seconds and load).
    results = json.loads(args.out.read_text())["groups"] if args.out.exists() else {}
    for name in args.groups.split(","):
        print(f"== {name}", flush=True)
        full = by_name[name]
        group = dataclasses.replace(full, functions=tuple(args.functions.split(","))) if args.functions else full
        previous = results.get(name)
        result, found = run_group(group, args.tree.resolve(), root, group.max_children or args.max_children,
                                  run=not args.no_run)
        if args.functions:
            # Some functions rerun: merged onto the group's last full run, if it scored this source.
            if previous is None or "not_killed" not in previous or previous.get("files_sha") != result["files_sha"]:
                print(f"   {name}: no full run of this source in {args.out} to merge onto; reporting only "
                      f"the {len(found)} rerun mutants", flush=True)
            else:
                every = statuses(root / name, full)  # every mutant of the group (unrun ones 'not checked')
                found = merged(previous, found, every)
                result |= {"functions": list(full.functions), "seconds": previous["seconds"],
                           "load_1min": previous["load_1min"], "when_utc": previous["when_utc"],
                           "reruns": previous.get("reruns", []) + [
                               {"when_utc": result["when_utc"], "functions": list(group.functions),
                                "seconds": result["seconds"], "load_1min": result["load_1min"]}]}
        elif args.no_run and previous is not None:  # re-scored, not re-run: the run's time still stands
            result |= {k: previous.get(k) for k in ("seconds", "load_1min", "when_utc", "max_children", "reruns")
                       if k in previous}
        results[name] = score(result, found, root / name, triage)
        if previous is not None:  # the runs this one replaced, in short: a group's before and after
            earlier = previous.get("earlier_runs", [])
            if not (args.functions or args.no_run):
                earlier = earlier + [{k: previous.get(k) for k in (
                    "when_utc", "mutants", "killed", "score", "seconds", "load_1min", "files_sha", "tests")}]
            results[name]["earlier_runs"] = earlier
        r = results[name]
        print(f"   {r['killed']}/{r['mutants']} killed ({100 * r['score']:.1f} %) in {r['seconds']} s "
              f"(load {r['load_1min']}); {len(r['survivors'])} survivors", flush=True)
    results = {g.name: results[g.name] for g in GROUPS if g.name in results}
    total = sum(r["mutants"] for r in results.values())
    killed = sum(r["killed"] for r in results.values())
    survivors = [s for r in results.values() for s in r["survivors"]]
    by_verdict: dict[str, int] = {}
    for s in survivors:
        by_verdict[s["verdict"]] = by_verdict.get(s["verdict"], 0) + 1
    import mutmut as mutmut_package

    report = {
        "tool": f"mutmut {mutmut_package.__version__}",
        "when_utc": now_utc(),
        "machine": "2-core shared dev box",
        "score": killed / total, "killed": killed, "mutants": total,
        # The groups' own run times added up (each ran at its own time and load: see the group).
        "seconds_total": round(sum(r["seconds"] or 0.0 for r in results.values()), 1),
        "groups_not_run": [g.name for g in GROUPS if g.name not in results],
        "survivors_by_verdict": by_verdict,
        "not_mutated": "decorated functions other than routes and property getters (bench/mutmut_decorated.py); "
                       "log lines and schema descriptions (do_not_mutate_patterns)",
        "groups": results,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2, ensure_ascii=False) + "\n")
    print(f"score {100 * killed / total:.1f} % ({killed}/{total}); survivors by verdict {by_verdict}; wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
