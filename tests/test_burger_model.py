"""One Burger: the viser/XR meshes and the headless renderer's samples come from the same solids."""

from __future__ import annotations

import numpy as np
import pytest

from rf.render.twin import burger_points
from rf.robot.burger_mesh import burger_meshes
from rf.robot.burger_model import BODY_CENTER_X_M


def test_meshes_and_headless_samples_share_the_burgers_dimensions() -> None:
    mesh = np.concatenate([m.vertices for m in burger_meshes()])
    samples = burger_points().points_base
    for cloud in (mesh, samples):
        lo, hi = cloud.min(axis=0), cloud.max(axis=0)
        # 178 mm wide over the wheels, 192 mm tall (ROBOTIS data sheet)
        assert hi[1] - lo[1] == pytest.approx(0.178, abs=1e-3)
        assert hi[2] == pytest.approx(0.192, abs=1e-3) and lo[2] == pytest.approx(0.0, abs=1e-3)
    np.testing.assert_allclose(mesh.min(axis=0), samples.min(axis=0), atol=2e-3)
    np.testing.assert_allclose(mesh.max(axis=0), samples.max(axis=0), atol=2e-3)


def test_cut_twin_keeps_only_what_is_behind_the_body_centre() -> None:
    cut = np.concatenate([m.vertices for m in burger_meshes(cut_x_m=BODY_CENTER_X_M)])
    assert cut[:, 0].max() <= BODY_CENTER_X_M + 1e-6
    assert {m.name for m in burger_meshes(cut_x_m=BODY_CENTER_X_M)} >= {"plates", "lidar"}

