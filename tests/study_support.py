"""An in-process runtime with the paper's study loaded, for tests that drive the study runner
without a server process (tests/test_study_runner.py, tests/test_token_rules.py): a sim config
with no camera or scene, the study's results and the recordings under the test's tmp_path."""

from __future__ import annotations

import contextlib
import pathlib
from collections.abc import Iterator

import yaml

from rf.config import parse_config
from rf.links.base import RobotLink
from rf.study.design import load_study
from server.runtime import Runtime
from server.study import StudyRunner
from server.threaded import free_port

REPO = pathlib.Path(__file__).resolve().parent.parent


def config_for(tmp_path: pathlib.Path):
    return parse_config({
        "link": {"type": "sim", "maze": "maze.yaml", "camera": {"enabled": False}},
        "scene": {"enabled": False},
        "teleop": {"max_linear_mps": 0.22, "max_angular_rps": 2.0},
        "record": {"dir": str(tmp_path / "recordings")},
        "server": {"viser_port": free_port()},
    }, REPO / "configs")


def study_file(tmp_path: pathlib.Path) -> pathlib.Path:
    data = yaml.safe_load((REPO / "configs" / "study_paper.yaml").read_text())
    data["results_dir"] = str(tmp_path / "results")
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@contextlib.contextmanager
def study_runtime(tmp_path: pathlib.Path, link: RobotLink, with_viewer: bool) -> Iterator[Runtime]:
    """A runtime over `link` (started here) with the study (and, asked, its 3D view: viser on
    loopback); the rest of the runtime (arbiter thread, fusion) not started. Closed on exit."""
    link.start()
    runtime = Runtime(config_for(tmp_path), link=link, with_viewer=with_viewer)
    if with_viewer:
        runtime.viewer.start()
    runtime.study = StudyRunner(runtime, load_study(study_file(tmp_path)))
    try:
        yield runtime
    finally:
        runtime.recording.stop()
        if with_viewer:
            runtime.viewer.close()
        runtime.arbiter.close()
