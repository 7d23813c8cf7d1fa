"""`rf sim run | snapshot` (export-scene is covered in test_sim_maze.py)."""

from __future__ import annotations

import json
import re

import cv2
import numpy as np

from rf.cli import main


def test_run_drives_the_route_and_reports_goals(capsys):
    assert main(["sim", "run", "--seconds", "60", "--route", "D", "--json"]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    goals = [line for line in lines if line.get("event") == "sim_goal_reached"]
    assert [g["goal"] for g in goals] == ["T1", "T2", "T3"] and goals[-1]["route"] == "D"
    assert lines[-1]["state"] and lines[-1]["next_goal"] is None
    assert all(line.get("event") != "collision" for line in lines)


def test_run_idle_prints_state_each_second(capsys):
    assert main(["sim", "run", "--seconds", "3", "--idle"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 4 and out[-1].startswith("t=   3.0 s") and "x=-1.500" in out[-1]  # t = 0, 1, 2, 3


def test_snapshot_writes_colour_and_depth(tmp_path, capsys):
    out = tmp_path / "frame.png"
    assert main(["sim", "snapshot", "--out", str(out), "--pose", "-0.5", "0.7", "-1.57", "--size", "320", "180"]) == 0
    color = cv2.imread(str(out))
    depth = cv2.imread(str(tmp_path / "frame_depth.png"))
    assert color.shape == depth.shape == (180, 320, 3)
    assert len(np.unique(color.reshape(-1, 3), axis=0)) > 20
    m = re.search(r"depth ([\d.]+)\.\.([\d.]+) m, (\d+)% valid", capsys.readouterr().out)
    assert m and 0.1 <= float(m[1]) < float(m[2]) <= 2.5  # the sensor range
    assert abs(100 * np.mean(depth.any(axis=2)) - int(m[3])) <= 1  # black = no reading, as reported


def test_bad_arguments_exit_2_with_one_line(capsys, tmp_path):
    assert main(["sim", "run", "--route", "nope"]) == 2
    assert main(["sim", "run", "--seconds", "-1"]) == 2
    assert main(["sim", "snapshot", "--out", str(tmp_path / "x.png"), "--pose", "0", "0", "0", "--size", "0", "10"]) == 2
    assert main(["sim", "export-scene", str(tmp_path / "x.ply"), "--gaussians", "0"]) == 2
    assert main(["sim", "export-scene", str(tmp_path / "no" / "dir" / "x.ply"), "--gaussians", "10"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 5 and all(line.startswith("rf sim: ") for line in err)
