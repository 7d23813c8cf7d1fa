"""`rf info`, `rf convert`, `rf clean`, `rf register` through `rf.cli.main`."""

from __future__ import annotations

import pathlib

import numpy as np
import pytest
import viser.transforms as vtf
import yaml

from rf.cli import main
from rf.frames import Sim3
from rf.scene.io import load_scene, save_scene
from rf.scene.synthetic import random_scene


def test_info_on_the_guitar(fixtures_dir: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["info", str(fixtures_dir / "splats" / "guitar.compressed.ply")]) == 0
    out = capsys.readouterr().out
    assert "gaussians:  90854" in out and "sh_degree:  0" in out
    assert "bounds_min: [-0.6550, -4.2923, -0.5276]" in out
    assert "up_axis:" in out


def test_convert_spz_to_ply_and_splat(fixtures_dir: pathlib.Path, tmp_path: pathlib.Path) -> None:
    src = fixtures_dir / "splats" / "train-3.spz"
    assert main(["convert", str(src), str(tmp_path / "t.ply")]) == 0
    original = load_scene(src)
    converted = load_scene(tmp_path / "t.ply")
    assert np.array_equal(converted.means, original.means) and converted.sh_degree == 3
    assert main(["convert", str(tmp_path / "t.ply"), str(tmp_path / "t.splat")]) == 0
    assert load_scene(tmp_path / "t.splat").count == 3


def test_clean_applies_every_step(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    save_scene(random_scene(3000, 3, seed=1), tmp_path / "in.ply")
    argv = ["clean", str(tmp_path / "in.ply"), str(tmp_path / "out.ply"), "--crop", "-0.5", "-0.5", "-0.5",
            "0.5", "0.5", "0.5", "--min-opacity", "0.2", "--remove-outliers", "--sh-degree", "1"]  # fmt: skip
    assert main(argv) == 0
    out = load_scene(tmp_path / "out.ply")
    assert 0 < out.count < 3000 * 0.2
    assert np.all(np.abs(out.means) <= 0.5) and np.all(out.opacities >= 0.2) and out.sh_degree == 1
    assert "crop →" in capsys.readouterr().out


def test_register_prints_config_yaml(tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]) -> None:
    truth = Sim3(1.7, vtf.SO3.from_rpy_radians(-1.5, 0.1, 0.3), np.array([1.0, 2.0, 0.5]))
    scene_pts = np.random.default_rng(0).uniform(-3, 3, (6, 3))
    world_pts = truth.apply(scene_pts)
    lines = ["scene_x,scene_y,scene_z,world_x,world_y,world_z"]
    lines += [",".join(f"{v:.9f}" for v in np.r_[s, w]) for s, w in zip(scene_pts, world_pts)]
    (tmp_path / "pairs.csv").write_text("\n".join(lines) + "\n")
    assert main(["register", "--pairs", str(tmp_path / "pairs.csv")]) == 0
    out = capsys.readouterr().out
    doc = yaml.safe_load(out)
    T = Sim3.from_config(doc["T_world_scene"])
    assert np.allclose(T.as_matrix(), truth.as_matrix(), atol=1e-4)  # printed to 0.1 mm, not float noise
    numbers = [v for v in [doc["T_world_scene"]["scale"], *doc["T_world_scene"]["rotation_wxyz"],
                           *doc["T_world_scene"]["translation"]]]
    assert all(len(repr(v)) <= 10 for v in numbers), out  # not 17 digits of float noise
    assert "# rms_residual_m: 0.0000 over 6 pairs" in out


@pytest.mark.parametrize(
    ("argv_tail", "message"),
    [
        (["info", "{tmp}/missing.ply"], "missing.ply: cannot read"),
        (["info", "{tmp}/bad.spz"], "bad.spz: not an .spz file"),
        (["convert", "{tmp}/ok.ply", "{tmp}/out.spz"], "cannot write"),
        (["clean", "{tmp}/ok.ply", "{tmp}/o.ply", "--min-opacity", "3"], "min opacity"),
        (["register", "--pairs", "{tmp}/line.csv"], "collinear"),
        (["register", "--pairs", "{tmp}/cols.csv"], "missing columns"),
    ],
)
def test_errors_exit_2_with_one_line(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str], argv_tail: list[str], message: str
) -> None:
    (tmp_path / "bad.spz").write_bytes(b"junk")
    save_scene(random_scene(20, 0), tmp_path / "ok.ply")
    (tmp_path / "line.csv").write_text(
        "scene_x,scene_y,scene_z,world_x,world_y,world_z\n" + "".join(f"{i},0,0,{i},1,0\n" for i in range(4))
    )
    (tmp_path / "cols.csv").write_text("a,b\n1,2\n")
    assert main([a.format(tmp=tmp_path) for a in argv_tail]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_rf_subprocess_exit_code(tmp_path: pathlib.Path) -> None:
    """The installed entry point behaves the same (no traceback on a bad file)."""
    import subprocess
    import sys

    (tmp_path / "x.splat").write_bytes(b"123")
    proc = subprocess.run([sys.executable, "-m", "rf.cli", "info", str(tmp_path / "x.splat")],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert proc.returncode == 2 and "32-byte" in proc.stderr and "Traceback" not in proc.stderr
