"""The `rf` command as a user meets it: version, logging options, and one-line errors with exit 2."""

from __future__ import annotations

import json
import logging
import os
import pathlib
import socket
import subprocess
import sys

import numpy as np
import pytest

from rf import config_files
from rf.cli import main
from rf.scene.io import load_scene, save_scene
from rf.scene.synthetic import random_scene

RF = [sys.executable, "-m", "rf.cli"]


def run_rf(*argv: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*RF, *argv], capture_output=True, text=True, timeout=timeout_s)


def sim_config(tmp_path: pathlib.Path, scene_path: pathlib.Path) -> pathlib.Path:
    """A valid sim config whose scene is `scene_path` (the camera off: nothing heavy starts)."""
    config = tmp_path / "app.yaml"
    config.write_text(
        f"link: {{type: sim, camera: {{enabled: false}}}}\n"
        f"robot: {{start_pose: {{x_m: -1.5, y_m: 0.7}}}}\n"
        f"scene: {{path: {scene_path}}}\n"
    )
    return config


def assert_one_line_error(result: subprocess.CompletedProcess[str], *fragments: str) -> None:
    assert result.returncode == 2, result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("rf "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    assert "console at" not in result.stdout + result.stderr
    assert "Traceback" not in result.stderr


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["--version"])
    assert exit_.value.code == 0
    assert capsys.readouterr().out.strip() == "rf (reality-fusion) 0.1.0"


@pytest.mark.parametrize("where", ["before", "after"])
def test_log_level_before_or_after_the_sub_command(where: str, tmp_path: pathlib.Path) -> None:
    save_scene(random_scene(50, seed=1), tmp_path / "s.ply")
    options = ["--log-level", "warning", "--log-json", str(tmp_path / "log.jsonl")]
    argv = [*options, "info", str(tmp_path / "s.ply")] if where == "before" else ["info", str(tmp_path / "s.ply"), *options]
    assert main(argv) == 0
    assert logging.getLogger().level == logging.WARNING
    logging.getLogger("rf.test").warning("audit-like %s", "record", extra={"client": "127.0.0.1:5", "holder": "ops"})
    logging.getLogger("rf.test").info("below the level")
    records = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert [(r["level"], r["logger"], r["message"], r["client"], r["holder"]) for r in records] == [
        ("WARNING", "rf.test", "audit-like record", "127.0.0.1:5", "ops")
    ]
    assert main(["-v", "info", str(tmp_path / "s.ply")]) == 0
    assert logging.getLogger().level == logging.DEBUG
    assert main(["info", str(tmp_path / "s.ply"), "-v"]) == 0
    assert logging.getLogger().level == logging.DEBUG


def test_serve_missing_scene_file(tmp_path: pathlib.Path) -> None:
    result = run_rf("serve", "--config", str(sim_config(tmp_path, tmp_path / "nowhere.ply")), "--port", "0")
    assert_one_line_error(result, "nowhere.ply", "cannot read")


def test_serve_text_file_named_ply(tmp_path: pathlib.Path) -> None:
    (tmp_path / "notes.ply").write_text("these are notes, not a scene\n")
    result = run_rf("serve", "--config", str(sim_config(tmp_path, tmp_path / "notes.ply")), "--port", "0")
    assert_one_line_error(result, "notes.ply", "not a PLY file")


def test_serve_missing_config(tmp_path: pathlib.Path) -> None:
    assert_one_line_error(run_rf("serve", "--config", str(tmp_path / "none.yaml")), "none.yaml", "cannot read")


def test_serve_port_in_use(tmp_path: pathlib.Path) -> None:
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        result = run_rf("serve", "--config", str(sim_config(tmp_path, tmp_path / "x.ply")), "--port", str(port))
    assert_one_line_error(result, f"127.0.0.1:{port}", "in use", "another with --port (make run PORT=8001)")


def test_rf_alone_prints_the_commands() -> None:
    result = run_rf()
    assert result.returncode == 2 and "required" not in result.stderr, result.stderr
    for command in ("serve", "config", "info", "convert", "sim", "render", "record", "study"):
        assert f"    {command} " in result.stdout, result.stdout


@pytest.mark.parametrize("host", ["0.0.0.0", "::"])
def test_a_wildcard_host_is_announced_as_an_address_a_browser_can_open(host: str) -> None:
    from server.lan import reachable_hosts

    if host == "::" and not socket.has_ipv6:
        pytest.skip("no IPv6 here")
    for name in reachable_hosts(host):
        address = name.strip("[]")
        assert address not in ("0.0.0.0", "::", "")
        with socket.create_server((address, 0), family=socket.AF_INET6 if ":" in address else socket.AF_INET):
            pass  # an address of this machine: it binds
    assert reachable_hosts("127.0.0.1") == ["127.0.0.1"] and reachable_hosts("robot-pc.local") == ["robot-pc.local"]


def test_render_into_a_missing_folder(tmp_path: pathlib.Path) -> None:
    save_scene(random_scene(50, seed=1), tmp_path / "s.ply")
    out = tmp_path / "missing" / "dir" / "x.png"
    result = run_rf("render", str(tmp_path / "s.ply"), "--look-at", "2", "0", "0", "0", "0", "0", "-o", str(out))
    assert_one_line_error(result, str(out.parent), "does not exist")
    assert not out.parent.exists()


@pytest.mark.parametrize(("umask", "mode"), [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_scenes_respect_the_umask(tmp_path: pathlib.Path, umask: int, mode: int) -> None:
    old = os.umask(umask)
    try:
        save_scene(random_scene(20, seed=2), tmp_path / "s.ply")
    finally:
        os.umask(old)
    assert (tmp_path / "s.ply").stat().st_mode & 0o777 == mode
    assert np.array_equal(load_scene(tmp_path / "s.ply").means, random_scene(20, seed=2).means)


def test_shipped_configs_load() -> None:
    from rf.config import load_config

    assert config_files.names() == ["maze.yaml", "sim_fleet.yaml", "sim_maze.yaml", "study_paper.yaml", "turtlebot3_opencr.yaml",
                                    "turtlebot3_realsense_oakd.yaml", "turtlebot3_rosbridge.yaml",
                                    "turtlebot3_zedm_stereo.yaml", "turtlebot3_zenoh.yaml"]
    config = load_config(config_files.packaged(config_files.DEFAULT_APP_CONFIG))
    assert config.link.type == "sim"
    assert config.link.maze_path(config.base_dir) == config_files.packaged("maze.yaml")
    with pytest.raises(KeyError, match="shipped: maze.yaml"):
        config_files.packaged("nope.yaml")


def test_config_copy_writes_a_shipped_config_once(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    dest = tmp_path / "robot.yaml"
    assert main(["config", "copy", "turtlebot3_rosbridge.yaml", str(dest)]) == 0
    assert dest.read_text() == config_files.packaged("turtlebot3_rosbridge.yaml").read_text()
    dest.write_text("# edited\n")
    assert main(["config", "copy", "turtlebot3_rosbridge.yaml", str(dest)]) == 2
    assert dest.read_text() == "# edited\n"  # never overwritten
    assert main(["config", "copy", "nope.yaml", str(tmp_path / "x.yaml")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"rf config: cannot write {dest}: File exists",
                   "rf config: no shipped config 'nope.yaml'; shipped: maze.yaml, sim_fleet.yaml, sim_maze.yaml, "
                   "study_paper.yaml, turtlebot3_opencr.yaml, turtlebot3_realsense_oakd.yaml, turtlebot3_rosbridge.yaml, "
                   "turtlebot3_zedm_stereo.yaml, turtlebot3_zenoh.yaml"]  # fmt: skip
