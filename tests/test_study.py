"""Study mode: counterbalanced assignment, the summary statistics, and a scripted participant
driving a full three-condition session through the REST API against the simulator."""

from __future__ import annotations

import collections
import csv
import itertools
import json
import math
import pathlib
import statistics
import threading
import time

import numpy as np
import pytest
import yaml
from scipy import stats

from rf.cli import main as rf_main
from rf.config import parse_config
from rf.record.reader import Recording
from rf.sim.driver import heading_command
from rf.study.assignment import assign, balanced_latin_square
from rf.study.design import StudyError, load_study
from rf.study.summary import TLX_SCALES as TLX, holm, questionnaire_scores, summarise
from server.auth import AuthPolicy
from server.runtime import Runtime
from server.threaded import ThreadedServer, free_port
from support import wait_for

REPO = pathlib.Path(__file__).resolve().parent.parent


def test_the_paper_study_file_is_the_paper_design():
    design = load_study(REPO / "configs" / "study_paper.yaml")
    assert design.participants == 24 and design.routes == ["A", "B", "C", "D"]
    c = design.conditions
    assert list(c) == ["C1", "C2", "C3"]
    assert (c["C1"].layers["splats"], c["C1"].camera) == (False, "free")  # live points only, exocentric
    assert (c["C2"].layers["splats"], c["C2"].camera) == (True, "free")  # fusion, exocentric
    assert (c["C3"].layers["splats"], c["C3"].camera) == (True, "follow")  # fusion, egocentric
    assert all(x.layers["live"] for x in c.values())
    assert {(x.max_linear_mps, x.max_angular_rps) for x in c.values()} == {(0.05, 0.5)}  # §V-C caps


@pytest.mark.parametrize("n", [2, 3, 4, 5])
def test_balanced_latin_square_is_latin_and_balances_carry_over(n):
    rows = balanced_latin_square(n)
    assert len(rows) == (n if n % 2 == 0 else 2 * n)
    for row in rows:
        assert sorted(row) == list(range(n))
    for k in range(n):  # each condition equally often at each position
        assert collections.Counter(row[k] for row in rows) == {c: len(rows) // n for c in range(n)}
    pairs = collections.Counter((a, b) for row in rows for a, b in zip(row, row[1:]))
    assert set(pairs) == {(a, b) for a in range(n) for b in range(n) if a != b}
    assert len(set(pairs.values())) == 1  # every condition follows every other equally often


def test_assignment_of_24_participants_balances_conditions_routes_and_carry_over():
    design = load_study(REPO / "configs" / "study_paper.yaml")
    sessions = assign(design.participants, list(design.conditions), design.routes)
    assert len(sessions) == 24
    position = collections.Counter((t.position, t.condition) for s in sessions for t in s)
    assert set(position.values()) == {8}  # 24 participants / 3 conditions, at each of 3 positions
    carry = collections.Counter((a.condition, b.condition) for s in sessions for a, b in zip(s, s[1:]))
    assert len(carry) == 6 and set(carry.values()) == {8}  # 48 transitions over 6 ordered pairs
    for s in sessions:
        assert len({t.route for t in s}) == 3  # a different route per condition
        assert sorted(t.condition for t in s) == ["C1", "C2", "C3"]
    by_route = collections.Counter((t.condition, t.route) for s in sessions for t in s)
    assert len(by_route) == 12 and set(by_route.values()) == {6}  # each condition on each route alike
    by_position_route = collections.Counter((t.position, t.route) for s in sessions for t in s)
    assert set(by_position_route.values()) == {6}


def test_holm_and_the_summary_match_scipy(tmp_path):
    assert holm([0.01, 0.04, 0.03]) == pytest.approx([0.03, 0.06, 0.06])
    assert holm([0.5, 0.001]) == pytest.approx([0.5, 0.002])
    times = {  # six participants, C1 clearly slower
        "C1": [120.0, 131.0, 118.0, 140.0, 125.0, 150.0],
        "C2": [100.0, 104.0, 99.0, 120.0, 101.0, 111.0],
        "C3": [98.0, 107.0, 95.0, 118.0, 104.0, 109.0],
    }
    path = tmp_path / "results.csv"
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["participant", "trial_id", "condition", "status", "practice", "task_time_s"])
        for cond, values in times.items():
            for i, t in enumerate(values):
                w.writerow([f"P{i + 1:02d}", f"P{i + 1:02d}-{cond}", cond, "completed", "False", t])
        w.writerow(["P01", "P01-x", "C1", "aborted", "False", ""])  # ignored
        w.writerow(["P01", "P01-p", "C1", "completed", "True", "999"])  # a practice run: ignored
    [task] = summarise(path)
    c1 = next(c for c in task.conditions if c.condition == "C1")
    assert (c1.n, c1.mean_s, c1.median_s) == (6, pytest.approx(130.6666, abs=1e-3), 128.0)
    assert c1.sd_s == pytest.approx(stats.tstd(times["C1"]))
    pairs = list(itertools.combinations(times, 2))
    reference = {(a, b): stats.wilcoxon(times[a], times[b], method="approx") for a, b in pairs}
    adjusted = dict(zip(pairs, holm([reference[k].pvalue for k in pairs])))
    for t in task.tests:
        ref = reference[(t.a, t.b)]
        assert (t.statistic, t.p, t.p_holm) == (pytest.approx(ref.statistic), pytest.approx(ref.pvalue), pytest.approx(adjusted[(t.a, t.b)]))
        assert t.z == pytest.approx(-abs(ref.zstatistic)) and t.r == pytest.approx(t.z / math.sqrt(6))


def test_the_summary_finds_known_effects_and_joins_questionnaires(tmp_path):
    """24 synthetic participants: C1 slower with more workload and sickness equal, C3 sicker; the
    Z and r of each pair against scipy, the questionnaire scores by their definitions."""
    rng = np.random.default_rng(7)
    n, conditions = 24, ("C1", "C2", "C3")
    rows, questionnaire = [], []
    for p in range(n):
        for k, cond in enumerate(conditions):
            trial_id = f"P{p + 1:02d}-{k + 1}"
            rows.append([f"P{p + 1:02d}", trial_id, cond, "completed", "False",
                         (140.0 if cond == "C1" else 100.0) + rng.normal(0, 8)])
            tlx = np.clip(rng.normal(60 if cond == "C1" else 40, 8, 6), 0, 100)
            weights = [5, 4, 3, 2, 1, 0]
            sart = [rng.integers(1, 8), rng.integers(1, 8), rng.integers(1, 8)]
            ssq = np.clip(rng.poisson(1.5 if cond == "C3" else 0.3, 16), 0, 3)
            questionnaire.append([trial_id, *tlx.round(1), *weights, *sart, *ssq])
    results = tmp_path / "results.csv"
    with open(results, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["participant", "trial_id", "condition", "status", "practice", "task_time_s"])
        w.writerows(rows)
    sheet = tmp_path / "questionnaires.csv"
    with open(sheet, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["trial_id", *(f"tlx_{s}" for s in TLX), *(f"tlx_w_{s}" for s in TLX),
                    "sart_demand", "sart_supply", "sart_understanding", *(f"ssq_{i}" for i in range(1, 17))])
        w.writerows(questionnaire)
    measures = {m.measure: m for m in summarise(results, [sheet])}
    assert set(measures) == {"task_time_s", "tlx_raw", "tlx_weighted", "sart", "ssq_nausea", "ssq_oculomotor",
                             "ssq_disorientation", "ssq_total"}
    q = questionnaire[0]
    scores = questionnaire_scores(dict(zip(["trial_id", *(f"tlx_{s}" for s in TLX), *(f"tlx_w_{s}" for s in TLX),
                                            "sart_demand", "sart_supply", "sart_understanding",
                                            *(f"ssq_{i}" for i in range(1, 17))], map(str, q))))
    assert scores["tlx_raw"] == pytest.approx(np.mean(q[1:7]))
    assert scores["tlx_weighted"] == pytest.approx(np.dot(q[7:13], q[1:7]) / 15)
    assert scores["sart"] == pytest.approx(q[15] - (q[13] - q[14]))
    ssq = dict(zip(range(1, 17), q[16:]))
    assert scores["ssq_total"] == pytest.approx(3.74 * sum(ssq[i] for i in (1, 6, 7, 8, 9, 15, 16, 1, 2, 3, 4, 5, 9, 11,
                                                                              5, 8, 10, 11, 12, 13, 14)))
    for name, m in measures.items():
        values = {}  # recomputed here: {condition: [score per participant]}
        for p in range(n):
            for k, cond in enumerate(conditions):
                values.setdefault(cond, []).append(rows[p * 3 + k][5] if name == "task_time_s" else
                                                   questionnaire_scores(dict(zip(
                                                       ["trial_id", *(f"tlx_{s}" for s in TLX), *(f"tlx_w_{s}" for s in TLX),
                                                        "sart_demand", "sart_supply", "sart_understanding",
                                                        *(f"ssq_{i}" for i in range(1, 17))],
                                                       map(str, questionnaire[p * 3 + k]))))[name])
        for t in m.tests:
            ref = stats.wilcoxon(values[t.a], values[t.b], method="approx")
            assert t.n == n and t.p == pytest.approx(ref.pvalue) and t.z == pytest.approx(-abs(ref.zstatistic))
            assert t.r == pytest.approx(t.z / math.sqrt(n))
    task = {(t.a, t.b): t for t in measures["task_time_s"].tests}
    assert task[("C1", "C2")].p_holm < 0.001 and task[("C1", "C2")].r < -0.8  # the known large effect
    assert task[("C2", "C3")].p_holm > 0.05  # none there
    ssq = {(t.a, t.b): t for t in measures["ssq_total"].tests}
    assert ssq[("C2", "C3")].p_holm < 0.01 and ssq[("C1", "C2")].p_holm > 0.05
    assert rf_main(["study", "summary", str(results), "--questionnaire", str(sheet)]) == 0


def test_a_study_file_with_too_few_routes_is_refused(tmp_path):
    bad = yaml.safe_load((REPO / "configs" / "study_paper.yaml").read_text())
    bad["routes"] = ["A", "B"]
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(bad))
    with pytest.raises(StudyError, match="3 conditions need at least as many routes"):
        load_study(tmp_path / "s.yaml")


# ---------------------------------------------------------------------------- scripted session
CAP_LINEAR, CAP_ANGULAR = 0.2, 1.5


def scripted_study(tmp_path: pathlib.Path) -> pathlib.Path:
    """The paper's design with faster caps (a scripted participant needs no safety margin)."""
    data = yaml.safe_load((REPO / "configs" / "study_paper.yaml").read_text())
    data["results_dir"] = str(tmp_path / "results")
    for condition in data["conditions"].values():
        condition["max_linear_mps"], condition["max_angular_rps"] = CAP_LINEAR, CAP_ANGULAR
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


class ScriptedParticipant:
    """Drives towards the goal the API shows next, reading the shown pose from the API (the sim's
    route law), and notes how far the shown pose is from the simulator's truth while a trial runs."""

    def __init__(self, http, lease_id: str) -> None:
        self.http, self.lease_id = http, lease_id
        self._stop = threading.Event()
        self.refused: list[str] = []
        self.errors_m: dict[str, list[float]] = collections.defaultdict(list)  # trial id → |shown − truth|
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            goals = self.http.get("/api/v1/goals").json()
            state = self.http.get("/api/v1/state").json()
            study = state["study"]
            pose, truth = state["pose_world"], state["truth_pose_world"]
            if study and study["phase"] == "running" and pose and truth:
                self.errors_m[study["trial_id"] + ("p" if study["practice"] else "")].append(
                    math.hypot(pose["x_m"] - truth["x_m"], pose["y_m"] - truth["y_m"]))
            linear = angular = 0.0  # between trials: holding the controller still keeps the lease
            if goals["active_route"] and goals["next_index"] is not None and pose:
                gx, gy = goals["routes"][goals["active_route"]][goals["next_index"]]
                linear, angular = heading_command((pose["x_m"], pose["y_m"], pose["yaw_rad"]), (gx, gy),
                                                  CAP_LINEAR, CAP_ANGULAR)
            r = self.http.post("/api/v1/drive", json={"lease_id": self.lease_id, "linear_mps": linear,
                                                      "angular_rps": angular, "lifetime_s": 0.3})
            if r.status_code != 200:
                self.refused.append(r.text)
            time.sleep(0.02)

    def close(self) -> None:
        self._stop.set()
        self.thread.join(timeout=5)


STUDY_SIM = {  # drifting odometry, so the localiser's correction grows during every trial
    "link": {"type": "sim", "maze": "maze.yaml", "speed_factor": 2.0,
             "camera": {"width": 320, "height": 180, "rate_hz": 10},
             "odometry": {"linear_scale_error": 0.04, "angular_scale_error": 0.03, "yaw_drift_rps": 0.004}},
    "robot": {"start_pose": {"x_m": -1.5, "y_m": 0.7, "yaw_rad": 0.0}},
    "scene": {"maze": {"n_gaussians": 200_000, "seed": 0}},
    "teleop": {"max_linear_mps": 0.22, "max_angular_rps": 2.0, "lease_timeout_s": 30.0,  # a loaded machine's polls
               "ramp_linear_mps_per_tick": 0.05, "ramp_angular_rps_per_tick": 0.5},
}
ERRORS_OUT = REPO / "bench" / "results" / "study_pose_errors.json"


def wait_trial(http, what: str) -> None:
    """Until the running trial ends; on a timeout, say where the robot was."""
    try:
        wait_for(lambda: http.get("/api/v1/study").json()["phase"] != "running", timeout_s=240, what=what, poll_s=0.2)
    except AssertionError as exc:
        state = http.get("/api/v1/state").json()
        raise AssertionError(f"{exc}: pose {state['pose_world']}, truth {state['truth_pose_world']}, "
                             f"goal {http.get('/api/v1/goals').json()['next_index']}, lag {state['link_lag_s']}, "
                             f"events {[e['message'] for e in state['link_events']]}") from None


def _refused_during_trial(http, lease_id: str) -> dict[str, str]:
    """Every surface's attempt to change the running C1 trial's condition: {what: 409 detail}."""
    attempts = {
        "layer": http.put("/api/v1/view", json={"layers": {"splats": True}}),
        "route": http.post("/api/v1/goals", json={"route": "B"}),
        "xr_mode": http.put("/api/v1/xr/mode", json={"mode": "follow"}),
        "caps": http.put("/api/v1/teleop/caps", json={"max_linear_mps": 0.1, "max_angular_rps": 1.0}),
        "camera": http.put("/api/v1/camera", json={"mode": "follow", "console_tag": "no-such-view"}),
        "study_action": http.post("/api/v1/study/abort", json={"reason": "not the driver"}),  # no lease id
    }
    for what, r in attempts.items():
        assert r.status_code == 409, (what, r.status_code, r.text)
    assert http.put("/api/v1/xr/mode", json={"mode": "free"}).status_code == 200  # the condition's own mode
    assert http.put("/api/v1/view", json={"layers": {"live": True}}).status_code == 200  # no change
    return {what: r.json()["detail"] for what, r in attempts.items()}


@pytest.mark.timeout(1200)  # eight trials of ~25 simulated seconds at speed_factor 2, on a loaded machine
def test_a_scripted_participant_runs_three_conditions_twice_from_a_known_start(tmp_path):
    """Two participants in a row, each C1-C3 (one trial aborted and repeated, one practice run):
    every trial starts from its route's start with the shown pose on the truth, and stays within
    3 cm of it while the localiser corrects drifting odometry. Changes during a trial are refused
    and in that trial's recording."""
    from rf.study.design import load_study as load
    from server.study import StudyRunner

    config = parse_config({**STUDY_SIM, "server": {"viser_port": free_port()}}, REPO / "configs")
    runtime = Runtime(config, with_viewer=True)
    runtime.study = StudyRunner(runtime, load(scripted_study(tmp_path)))
    server = ThreadedServer(runtime, AuthPolicy(None, loopback=True), start_timeout_s=180)  # builds the map first
    http = server.http
    participant = None
    refusals: dict[str, str] = {}
    try:
        wait_for(lambda: runtime.link.connected, what="sim link")
        lease_id = http.post("/api/v1/lease/acquire", json={"holder": "P01"}).json()["lease_id"]
        driver = {"lease_id": lease_id}
        participant = ScriptedParticipant(http, lease_id)  # holds the controller: the lease stays alive
        assert http.post("/api/v1/study/start", json=driver).status_code == 409  # no participant yet
        assert http.post("/api/v1/study/participant", json={"participant": 25, **driver}).status_code == 409
        assert http.post("/api/v1/study/participant", json={"participant": 1}).status_code == 409  # not the driver's
        seen = []
        for number in (1, 2):
            status = http.post("/api/v1/study/participant", json={"participant": number, **driver}).json()
            assert status["phase"] == "ready" and status["trial"]["position"] == 1
            if number == 1:  # a practice run first, then an attempt aborted and repeated
                assert http.post("/api/v1/study/start", json={"practice": True, **driver}).json()["practice"]
                wait_trial(http, "the practice run")
                http.post("/api/v1/study/start", json=driver)
                time.sleep(2.0)
                refusals = _refused_during_trial(http, lease_id)
                abort = http.post("/api/v1/study/abort", json={"reason": "participant asked to restart", **driver})
                assert abort.json()["phase"] == "ready"
            for position in (1, 2, 3):
                status = http.get("/api/v1/study").json()
                trial = status["trial"]
                assert status["phase"] == "ready" and trial["position"] == position
                condition = trial["condition"]
                state = http.get("/api/v1/state").json()
                assert state["layers"] == status["condition"]["layers"]  # every layer the condition's
                assert state["layers"]["splats"] is (condition != "C1") and not state["layers"]["changes"]
                assert state["camera_lock"] == ("follow" if condition == "C3" else "free")
                assert (state["max_linear_mps"], state["max_angular_rps"]) == (CAP_LINEAR, CAP_ANGULAR)
                start = http.post("/api/v1/study/start", json=driver)
                assert start.status_code == 200, start.text
                state = http.get("/api/v1/state").json()
                assert state["study"]["phase"] == "running" and state["study"]["goals_total"] == 3
                assert http.get("/api/v1/goals").json()["active_route"] == trial["route"]  # the first goal shows
                wait_trial(http, f"trial {condition} on route {trial['route']}")
                seen.append(http.get("/api/v1/study").json()["last_result"])
            assert http.get("/api/v1/study").json()["phase"] == "done"
            assert runtime.viewer.camera_lock is None and http.get("/api/v1/state").json()["camera_lock"] is None
    finally:
        if participant is not None:
            participant.close()
        server.close()
    assert participant.refused == []
    start_errors_m = runtime.study.start_errors_m
    trial_errors = {k: max(v) for k, v in participant.errors_m.items()}
    ERRORS_OUT.write_text(json.dumps({
        "start_error_m": start_errors_m, "max_error_m_per_trial": trial_errors,
        "median_error_m_per_trial": {k: statistics.median(v) for k, v in participant.errors_m.items()},
        "samples_per_trial": {k: len(v) for k, v in participant.errors_m.items()},
        "practice_series": participant.errors_m.get("P01-1p"),
    }, indent=1))
    assert max(start_errors_m) < 0.03, start_errors_m  # every trial starts where the robot is
    assert len(trial_errors) == 7 and max(trial_errors.values()) < 0.03, trial_errors  # 6 + aborted + practice
    rows = list(csv.DictReader(open(tmp_path / "results" / "results.csv")))
    assert [(r["participant"], r["status"], r["practice"], r["condition"]) for r in rows] == [
        ("P01", "completed", "True", "C1"), ("P01", "aborted", "False", "C1"), ("P01", "completed", "False", "C1"),
        ("P01", "completed", "False", "C2"), ("P01", "completed", "False", "C3"),
        ("P02", "completed", "False", "C2"), ("P02", "completed", "False", "C3"), ("P02", "completed", "False", "C1")]
    assert rows[1]["abort_reason"] == "participant asked to restart" and rows[1]["task_time_s"] == ""
    aborted = Recording(rows[1]["recording"])
    refused = [m for _, k, m in aborted.info().events if k == "study_refused"]
    assert len(refused) == len(refusals) and all(any(d in m for m in refused) for d in refusals.values())
    for row in rows[2:]:
        assert row["trial_id"] == f"{row['participant']}-{row['order_index']}"
        task_s, wall_s = float(row["task_time_s"]), float(row["task_time_wall_s"])
        path_m = float(row["path_length_m"])
        assert 3.5 < path_m < 6.0  # about 4.4 m of straight legs
        assert path_m / CAP_LINEAR < task_s < 120  # simulated seconds: no faster than the cap allows
        assert wall_s == pytest.approx(task_s / 2, rel=0.5)  # speed_factor 2 (a loaded machine lags)
        splits = [float(row[f"split_T{k}_s"]) for k in (1, 2, 3)]
        assert all(s > 0 for s in splits) and sum(splits) == pytest.approx(task_s, abs=0.05)
        assert 0 < float(row["mean_speed_mps"]) <= float(row["max_speed_mps"]) <= CAP_LINEAR * 1.01
        assert int(row["estops"]) == 0
        recording = Recording(row["recording"])
        assert recording.complete
        events = recording.info().events
        kinds = [k for _, k, _ in events]
        assert int(row["collisions"]) == kinds.count("collision")  # the row's count is the trial's bumps
        assert kinds.count("goal_reached") == 3 and kinds.count("trial_start_state") == 1
        finished = [m for _, k, m in events if k == "route_finished"]
        assert len(finished) == 1 and f"route {row['route']} finished" in finished[0]
    assert [r["task_time_s"] for r in seen] == [pytest.approx(float(r["task_time_s"]), abs=1e-3) for r in rows[2:]]
    assert rf_main(["study", "summary", str(tmp_path / "results" / "results.csv")]) == 0


def test_results_go_to_results_dir_or_the_working_directory_never_into_the_package(tmp_path, monkeypatch):
    shipped = REPO / "configs" / "study_paper.yaml"
    monkeypatch.chdir(tmp_path)
    assert load_study(shipped).results_dir == tmp_path / "results" / "reality-fusion-paper"  # the default
    assert load_study(shipped, tmp_path / "mine").results_dir == tmp_path / "mine"  # rf serve --results
    with pytest.raises(StudyError, match="inside the installed package"):
        load_study(shipped, REPO / "rf" / "results")
    inside = yaml.safe_load(shipped.read_text()) | {"results_dir": "results"}  # beside the shipped configs
    (REPO / "configs" / "_inside_test.yaml").write_text(yaml.safe_dump(inside))
    try:
        with pytest.raises(StudyError, match="inside the installed package"):
            load_study(REPO / "configs" / "_inside_test.yaml")
    finally:
        (REPO / "configs" / "_inside_test.yaml").unlink()


def test_a_condition_must_say_every_layer(tmp_path):
    data = yaml.safe_load((REPO / "configs" / "study_paper.yaml").read_text())
    del data["conditions"]["C1"]["layers"]["changes"]
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(data))
    with pytest.raises(StudyError, match="missing: changes"):
        load_study(tmp_path / "s.yaml")
