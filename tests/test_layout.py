"""The repository's layout: web/ and configs/ at the top level, installed as `server.web` and `rf.configs`.

The tests run against the editable install (`make setup`), so these check that its package
mapping (setup.py) points the two package names at the top-level folders, and that a folder left
at the old places (server/web/, rf/configs/) is named as the problem instead of quietly shadowing
the new ones. tests/test_wheel_install.py checks the same names in a built wheel.
"""

from __future__ import annotations

import importlib.resources
import pathlib
import shutil
import subprocess

import pytest

from conftest import REPO, require
from rf import config_files


def test_the_editable_install_finds_configs_and_pages_at_the_top_level() -> None:
    assert config_files.config_dir() == REPO / "configs"
    assert (REPO / "configs" / config_files.DEFAULT_APP_CONFIG).is_file()
    assert config_files.packaged("maze.yaml") == REPO / "configs" / "maze.yaml"
    from server.app import WEB_DIR

    assert WEB_DIR == REPO / "web"
    assert (WEB_DIR / "index.html").is_file() and (WEB_DIR / "xr" / "index.html").is_file()
    assert not (REPO / "server" / "web").exists() and not (REPO / "rf" / "configs").exists()


def test_configs_shadowed_by_a_namespace_name_the_stale_folder(monkeypatch: pytest.MonkeyPatch,
                                                               tmp_path: pathlib.Path) -> None:
    """A namespace package (two folders, or a stale rf/configs/ without __init__.py) is no config folder."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    from importlib.readers import MultiplexedPath

    monkeypatch.setattr(importlib.resources, "files", lambda name: MultiplexedPath(tmp_path / "a", tmp_path / "b"))
    with pytest.raises(RuntimeError, match=r"rf\.configs is not one folder.*stale rf/configs/"):
        config_files.config_dir()


def test_make_setup_removes_old_folders_holding_only_ignored_files(tmp_path: pathlib.Path) -> None:
    """`make stale-folders` (run by `make setup`) removes server/web/ and rf/configs/ left with only
    build output or caches, and keeps them when they hold a tracked or an untracked, not-ignored file."""
    require("git and make", bool(shutil.which("git") and shutil.which("make")), "apt-get install git make")
    shutil.copy2(REPO / "Makefile", tmp_path / "Makefile")
    shutil.copy2(REPO / ".gitignore", tmp_path / ".gitignore")
    run = lambda *cmd: subprocess.run(cmd, cwd=tmp_path, check=True, capture_output=True, text=True)  # noqa: E731
    run("git", "init", "-q")
    stale = [tmp_path / "server/web/xr/dist/xr.js", tmp_path / "rf/configs/__pycache__/cli.cpython-311.pyc"]
    for path in stale:
        path.parent.mkdir(parents=True)
        path.write_text("old")
    said = run("make", "--no-print-directory", "stale-folders").stdout
    assert not (tmp_path / "server/web").exists() and not (tmp_path / "rf/configs").exists(), said
    assert "removing server/web/" in said and "removing rf/configs/" in said

    for path in stale:
        path.parent.mkdir(parents=True)
        path.write_text("old")
    (tmp_path / "server/web/mine.js").write_text("someone's work")  # untracked, not ignored
    (tmp_path / "rf/configs/kept.yaml").write_text("a: 1")
    run("git", "add", "rf/configs/kept.yaml")  # tracked
    run("make", "--no-print-directory", "stale-folders")
    assert (tmp_path / "server/web/mine.js").is_file() and (tmp_path / "rf/configs/kept.yaml").is_file()
    assert not (tmp_path / "server/web/xr/dist").exists()  # the old bundle's place goes regardless


@pytest.mark.parametrize(("version", "accepted"), [("v12.22.9", False), ("v17.9.1", False), ("v18.0.0", True), ("v20.20.2", True)])
def test_make_setup_names_a_node_too_old_for_esbuild(tmp_path: pathlib.Path, version: str, accepted: bool) -> None:
    """Ubuntu 22.04's apt Node is 12: `make node-version` (run by `make setup`) refuses it in one line
    naming the README section, and accepts 18 and later. A stand-in `node` reports the version."""
    require("make and node", bool(shutil.which("make") and shutil.which("node")), "apt-get install make nodejs")
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    fake = bin_dir / "node"  # the real node, told to report `version`
    fake.write_text(f"#!/bin/sh\nif [ \"$1\" = --version ]; then echo {version}; exit 0; fi\n"
                    f"exec {shutil.which('node')} -e 'Object.defineProperty(process.versions, \"node\", "
                    f"{{value: \"{version[1:]}\"}}); eval(process.argv[1])' \"$2\"\n")
    fake.chmod(0o755)
    ran = subprocess.run(["make", "--no-print-directory", "-f", str(REPO / "Makefile"), "node-version"], cwd=tmp_path,
                         env={"PATH": f"{bin_dir}:/usr/bin:/bin"}, capture_output=True, text=True)  # fmt: skip
    assert (ran.returncode == 0) == accepted, ran.stdout + ran.stderr
    if not accepted:
        assert f"Node.js {version} is too old for esbuild (needs >= 18): see README, 'Node for the XR page'" in ran.stderr
